"""drake-us: autonomous atlas-based robotic ultrasound scanning of limb arteries, as one Drake Diagram.

One folder per pipeline stage (atlas, perception, registration, planning, control, imaging,
reconstruction); ``station.py`` builds the robot station, ``cli.py`` is the ``drake-us`` command.
"""

__version__ = "0.1.0"
