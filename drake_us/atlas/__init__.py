"""Atlas stage: the anatomical arm model (``anatomy``) and the label-volume atlas pipeline (``pipeline``)."""
