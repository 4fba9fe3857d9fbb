"""Every @wp.kernel and @wp.func of warpskin, grouped by concept.

Installed as ``warpskin.kernels`` (see pyproject.toml). Conventions:

- kernels are named verb_noun and take inputs first, outputs last;
- heavy kernels are 1-D over a flattened ``frames x items`` index and take a
  final ``start`` input so that :func:`warpskin.device.launch` can split one
  launch into chunks for a CPU thread pool (each chunk covers
  ``[start, start + dim)``);
- they compute in float32 and never hard-code a device.
"""
