# wide.yaml + subset.yaml: the wide network in the width comparison.
# The authors' wide configuration (64..1024 channels). Selectable as is; about 16x the default's
# inference time on 2 CPU cores (benchmarks/segmentation.py --wide).
network:
  features: [64, 128, 256, 512, 1024]
  attention_channels: 16

train:
  epochs: 1
  max_frames: 480
  batch_size: 8
  threads: 1
  val_frames: 300
