"""The autonomous scan end to end: the Diagram, ``drake-us scan`` / ``evaluate``, the run folder
and its pages (``report.html``, ``replay.html``)."""
