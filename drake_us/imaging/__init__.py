"""Ultrasound imaging: probe model, B-mode simulator, calibration phantom, frame sources, frame folder.

The functional core (``probe``, ``tissue``, ``bmode``, ``phantom``, ``frame_folder``) works on numpy
arrays without a Diagram; ``systems`` holds the LeafSystem shells (frame sources) and ``commands``
the ``drake-us ultrasound`` subcommands.
"""
