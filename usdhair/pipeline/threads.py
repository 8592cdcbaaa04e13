"""-j/--threads N: the thread count of numba's kernels and of Embree's BVH builds.

numba's count can be changed at any time (it is kept per thread: ``farm.use_threads``).
Embree's is the ``threads=N`` config string of the process's device, which Embree reads
once, when the device is created: so the count is handed to ``embree.binding`` before
the first scene is built (a setter, not an environment variable: the command passes a
checked int in the process that builds the scenes, and nothing leaks into the
environment of the next command run in the same process or of the processes it starts).
A device that already exists keeps its count, with a warning.
"""

from __future__ import annotations


def use_embree(threads) -> str | None:
    """Ask Embree's device for ``threads`` build threads (-j N; None: every hardware
    thread); a warning when the device was created earlier with another count, else None."""
    from usdhair.embree import binding

    if binding.set_device_threads(threads):
        return None
    return (
        f"-j {threads or 'all'}: Embree's device was created earlier in this process (a worker's "
        "earlier job) with another thread count and keeps it for BVH builds; numba uses the new one"
    )


def use_here(threads) -> str | None:
    """-j N for a render in this process: numba's thread count and Embree's device's (a
    count of None leaves both as they are); a warning or None."""
    if not threads:
        return None
    import numba

    numba.set_num_threads(threads)
    return use_embree(threads)
