"""Artery segmentation and tracking (U-Net, the paper's OF-UNet, OpenCV-DIS flow), training,
evaluation (Table I), prediction, and the ArterySegmenter / CenteringSystem Drake shells.

Layout: ``config.py`` (SegmentationConfig), ``networks.py``, ``flow.py``, ``metrics.py``,
``data.py`` (sweeps, prior perturbation, augmentation), ``train.py``, ``evaluate.py``,
``segmenter.py`` (frame-by-frame core), ``predict.py``, ``centering.py`` (the sigma^k law),
``systems.py`` (LeafSystems), ``dataset.py`` (``drake-us dataset`` on the B-mode simulator),
``synthetic.py`` (test sequences), ``checkpoint.py``, ``weights/`` (shipped checkpoints and
their loss curves), ``configs/`` (the YAML that trained them; the wide configuration),
``commands.py`` (CLI).
"""
