"""The top of the stack: the scan Diagram that wires every stage, running it in simulation, a volunteer case, the run folder and its report."""
