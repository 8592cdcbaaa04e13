// usdhair look-dev page: builds its controls from /api/schema (the HairShadingAPI
// definition), sends edits to the server (which checks them) and shows the frames the
// server streams over the WebSocket. Plain browser JavaScript, no build step.
"use strict";

const TOKEN = document.body.dataset.token;
const $ = (id) => document.getElementById(id);
let schema = null;
let state = null;
let gestureCounter = 0;

function url(path) {
  return path + (path.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(TOKEN);
}

async function call(path, body) {
  const response = await fetch(url(path), {
    method: body === undefined ? "GET" : "POST",
    headers: { "Content-Type": "application/json" },
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  let data = {};
  try { data = await response.json(); } catch (e) { data = { error: `HTTP ${response.status}` }; }
  if (data.error) showMessage(data.error);
  if (data.state) applyState(data.state);
  return data;
}

let messageTimer = null;
function showMessage(text, isError = true) {
  const box = $("message");
  box.textContent = text;
  box.hidden = false;
  box.style.background = isError ? "#6b1d1d" : "#1d4b2a";
  box.dataset.kind = isError ? "error" : "info";
  clearTimeout(messageTimer);
  messageTimer = setTimeout(() => { box.hidden = true; }, 8000);
}

// ---------------------------------------------------------------- colors as hex
function toHex(rgb) {
  return "#" + rgb.map((v) => Math.round(Math.min(1, Math.max(0, v)) * 255)
    .toString(16).padStart(2, "0")).join("");
}
function fromHex(hex) {
  return [1, 3, 5].map((i) => parseInt(hex.slice(i, i + 2), 16) / 255);
}

// ---------------------------------------------------------------- edits
// One request in flight per attribute; the latest value waits for it (slider drags).
const pending = {};
function sendEdit(name, value, gesture, row) {
  const slot = pending[name] || (pending[name] = { busy: false, next: null });
  if (slot.busy) { slot.next = [value, gesture, row]; return; }
  slot.busy = true;
  call("/api/edit", { prim: state.prim, name, value, gesture }).then((data) => {
    if (row) row.classList.toggle("invalid", Boolean(data.error));
    slot.busy = false;
    if (slot.next) { const next = slot.next; slot.next = null; sendEdit(name, ...next); }
  });
}

// Values come back as float32: show 0.7, not 0.699999988.
function shortNumber(v) { return Number(Number(v).toPrecision(5)); }

function numberInput(value) {
  const input = document.createElement("input");
  input.type = "number";
  input.step = "any";
  input.value = value;
  return input;
}

function sliderRange(control) {
  const [softMin, softMax] = control.soft;
  const [hardMin, hardMax] = control.hard;
  const lo = softMin ?? hardMin ?? Math.min(0, control.fallback);
  const hi = softMax ?? hardMax ?? Math.max(1, 2 * control.fallback);
  return [lo, hi];
}

function buildControl(name) {
  const control = schema.controls[name];
  const row = document.createElement("div");
  row.className = "control";
  row.dataset.name = name;
  const label = document.createElement("label");
  label.textContent = control.label;
  label.title = control.doc + "\n(" + name + ")";
  row.appendChild(label);

  if (control.kind === "float") {
    const [lo, hi] = sliderRange(control);
    const slider = document.createElement("input");
    slider.type = "range";
    slider.min = lo; slider.max = hi; slider.step = (hi - lo) / 1000;
    const entry = numberInput(0);
    let gesture = null;
    slider.addEventListener("pointerdown", () => { gesture = "g" + (++gestureCounter); row.dragging = true; });
    slider.addEventListener("pointerup", () => { row.dragging = false; });
    slider.addEventListener("input", () => {
      entry.value = Number(slider.value).toPrecision(4) * 1;
      sendEdit(name, Number(slider.value), gesture || "k" + (++gestureCounter), row);
    });
    slider.addEventListener("change", () => { gesture = null; row.dragging = false; });
    entry.addEventListener("change", () => {
      const v = entry.value.trim() === "" ? NaN : Number(entry.value);
      sendEdit(name, Number.isFinite(v) ? v : entry.value, null, row);
    });
    row.append(slider, entry);
    row.setValue = (v) => { slider.value = v; entry.value = shortNumber(v); };
  } else if (control.kind === "color") {
    const picker = document.createElement("input");
    picker.type = "color";
    const entries = document.createElement("span");
    const fields = [0, 1, 2].map(() => numberInput(0));
    entries.className = "rgb";
    fields.forEach((f) => entries.appendChild(f));
    picker.addEventListener("input", () => {
      const rgb = fromHex(picker.value);
      fields.forEach((f, i) => { f.value = rgb[i].toFixed(3); });
      sendEdit(name, rgb, "c" + name, row);
    });
    fields.forEach((f) => f.addEventListener("change", () => {
      sendEdit(name, fields.map((x) => Number(x.value)), null, row);
    }));
    row.append(picker, entries);
    row.setValue = (v) => { picker.value = toHex(v); fields.forEach((f, i) => { f.value = shortNumber(v[i]); }); };
  } else if (control.kind === "bool") {
    const box = document.createElement("input");
    box.type = "checkbox";
    box.addEventListener("change", () => sendEdit(name, box.checked, null, row));
    row.append(box, document.createElement("span"));
    row.setValue = (v) => { box.checked = v; };
  } else {
    const select = document.createElement("select");
    control.tokens.forEach((t) => select.add(new Option(t, t)));
    select.addEventListener("change", () => sendEdit(name, select.value, null, row));
    row.append(select, document.createElement("span"));
    row.setValue = (v) => { select.value = v; };
  }
  return row;
}

function buildPanels() {
  const root = $("panels");
  root.innerHTML = "";
  const parents = {};
  for (const panel of schema.panels) {
    const parts = panel.group.split(":");
    let container = root;
    let path = "";
    for (const part of parts) {
      path = path ? path + ":" + part : part;
      if (!parents[path]) {
        const details = document.createElement("details");
        details.open = parts.length === 1 && path !== "Other";
        details.dataset.group = path;
        const summary = document.createElement("summary");
        summary.textContent = part;
        details.appendChild(summary);
        container.appendChild(details);
        parents[path] = details;
      }
      container = parents[path];
    }
    panel.controls.forEach((name) => container.appendChild(buildControl(name)));
  }
}

// Which controls apply: the current model's, and the second set only when unlinked.
function updateVisibility() {
  const model = state.values[schema.modelAttribute];
  const linked = state.values[schema.linkAttribute];
  document.querySelectorAll(".control").forEach((row) => {
    const control = schema.controls[row.dataset.name];
    row.hidden = !control.models.includes(model) || (control.unlinkedOnly && linked);
  });
  // Innermost panels first, so a parent sees whether its sub-panels are hidden.
  [...document.querySelectorAll("details")].reverse().forEach((details) => {
    const visible = [...details.children].some((c) =>
      (c.classList.contains("control") || c.tagName === "DETAILS") && !c.hidden);
    details.hidden = !visible;
  });
}

function applyState(next) {
  state = next;
  const prim = $("prim");
  if (prim.options.length !== state.prims.length) {
    prim.innerHTML = "";
    state.prims.forEach((p) => prim.add(new Option(p, p)));
  }
  prim.value = state.prim;
  $("aov").value = state.aov;
  $("rig").value = state.rig;
  $("undo").disabled = !state.canUndo;
  $("redo").disabled = !state.canRedo;
  $("save").textContent = state.modified ? "Save look *" : "Save look";
  $("swap-a").disabled = !state.hasSnapshot;
  document.querySelectorAll(".control").forEach((row) => {
    if (!row.dragging) row.setValue(state.values[row.dataset.name]);   // not under the user's hand
  });
  updateVisibility();
}

// ---------------------------------------------------------------- frames
let lastMeta = null;
let objectUrl = null;
function connect() {
  const scheme = location.protocol === "https:" ? "wss:" : "ws:";
  const socket = new WebSocket(`${scheme}//${location.host}${url("/ws")}`);
  socket.binaryType = "blob";
  socket.onmessage = (event) => {
    if (typeof event.data === "string") {
      const meta = JSON.parse(event.data);
      if (meta.type === "error") { $("status").textContent = "render error"; showMessage(meta.error); return; }
      lastMeta = meta;
      return;
    }
    const previous = objectUrl;
    objectUrl = URL.createObjectURL(event.data);
    $("live").src = objectUrl;
    if (previous) URL.revokeObjectURL(previous);
    if (lastMeta) {
      document.body.dataset.frameVersion = lastMeta.version;
      document.body.dataset.generation = lastMeta.generation;
      document.body.dataset.spp = lastMeta.spp;
      const size = lastMeta.coarse > 1 ? `coarse (1 sample per ${lastMeta.coarse}x${lastMeta.coarse} pixels)`
        : `${lastMeta.spp}/${lastMeta.target} spp`;
      $("status").textContent = `${lastMeta.aov}: ${size}, ` +
        `${lastMeta.seconds.toFixed(2)} s since the last change` +
        (lastMeta.preview ? " (preview: dual-scattering multiple scattering)" : "");
      $("info").textContent = (lastMeta.warnings || []).join("\n");
      if (lastMeta.error) showMessage(lastMeta.error);
    }
  };
  socket.onclose = () => { $("status").textContent = "disconnected; retrying"; setTimeout(connect, 1000); };
}

// ---------------------------------------------------------------- camera and wipe
function setupViewer() {
  const stack = $("stack");
  let drag = null;
  let queued = { yaw: 0, pitch: 0 };
  let busy = false;
  const flush = () => {
    if (busy || (queued.yaw === 0 && queued.pitch === 0)) return;
    busy = true;
    const move = queued;
    queued = { yaw: 0, pitch: 0 };
    call("/api/orbit", move).then(() => { busy = false; flush(); });
  };
  stack.addEventListener("pointerdown", (e) => { drag = [e.clientX, e.clientY]; stack.setPointerCapture(e.pointerId); });
  stack.addEventListener("pointermove", (e) => {
    if (!drag) return;
    queued.yaw -= (e.clientX - drag[0]) * 0.4;
    queued.pitch += (e.clientY - drag[1]) * 0.4;
    drag = [e.clientX, e.clientY];
    flush();
  });
  stack.addEventListener("pointerup", () => { drag = null; flush(); });
  stack.addEventListener("wheel", (e) => {
    e.preventDefault();
    call("/api/orbit", { zoom: e.deltaY > 0 ? 1.1 : 1 / 1.1 });
  }, { passive: false });
  $("home").onclick = () => call("/api/orbit", { home: true });
  const wipe = () => {
    const show = state && state.hasSnapshot && Number($("wipe").value) > 0;
    $("wipe-a").hidden = !show;
    $("wipe-a").style.width = `${$("wipe").value}%`;
  };
  $("wipe").addEventListener("input", wipe);
  $("keep-a").onclick = () => call("/api/keep-a", {}).then(() => {
    $("image-a").src = url(`/render/a.png?t=${Date.now()}`);
    if (Number($("wipe").value) === 0) $("wipe").value = 50;
    wipe();
  });
  $("swap-a").onclick = () => call("/api/swap-a", {}).then(() => {
    $("image-a").src = url(`/render/a.png?t=${Date.now()}`);
    wipe();
  });
}

async function main() {
  schema = await call("/api/schema");
  schema.aovs.forEach((a) => $("aov").add(new Option(a, a)));
  schema.rigs.forEach((r) => $("rig").add(new Option(r, r)));
  buildPanels();
  applyState(await call("/api/state"));
  $("prim").onchange = () => call("/api/select", { prim: $("prim").value });
  $("aov").onchange = () => call("/api/aov", { aov: $("aov").value });
  $("rig").onchange = () => call("/api/rig", { rig: $("rig").value });
  $("undo").onclick = () => call("/api/undo", {});
  $("redo").onclick = () => call("/api/redo", {});
  $("save").onclick = () => call("/api/save", {}).then((data) => {
    if (data.ok) showMessage(`saved the look to ${data.result}`, false);
  });
  $("contact").href = url("/contact-sheet.png");
  document.addEventListener("keydown", (e) => {
    if ((e.ctrlKey || e.metaKey) && e.key.toLowerCase() === "z") {
      e.preventDefault();
      call(e.shiftKey ? "/api/redo" : "/api/undo", {});
    }
  });
  setupViewer();
  connect();
  document.body.dataset.ready = "1";
}

main();
