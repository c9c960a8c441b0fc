"""The top of the stack, above every stage: the scan Diagram that wires them (diagram.py,
pipeline.py), running it (simulate.py, run.py: the run folder), its report and replay
(report.py, replay.py, meshcat_scene.py), the evaluation protocol (evaluate.py) and the
`scan` / `evaluate` commands."""
