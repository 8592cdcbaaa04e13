"""The USD side: schema parameters, stage extraction into a ``Scene``, validation."""
