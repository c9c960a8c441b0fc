# The authors' wide configuration (64..1024 channels). Selectable as is; about 16x the default's
# inference time on 2 CPU cores (benchmarks/segmentation.py --wide).
network:
  features: [64, 128, 256, 512, 1024]
  attention_channels: 16
