# The settings that trained the shipped weights (drake_us/segmentation/weights/*.pt):
#   drake-us dataset --volunteers V1 V2 V3 V4 --sweeps 5 --frames 300 --out D
#   drake-us segment train --data D --model ofunet --config drake_us/segmentation/configs/shipped.yaml --out ofunet.pt
#   drake-us segment train --data D --model unet   --config drake_us/segmentation/configs/shipped.yaml --out unet.pt
# Both networks: the same frames, order, augmentation and schedule (one seed). 2 epochs over a
# 3200-frame random subset of the 5400 training frames (the 2-core machine was shared).
train:
  epochs: 2
  max_frames: 3200
  batch_size: 16
  threads: 1        # the two trainings ran side by side on the 2-core machine
  val_frames: 300
