# The settings that trained the shipped weights (drake_us/segmentation/weights/*.pt):
#   drake-us dataset --volunteers V1 V2 V3 V4 --sweeps 5 --frames 300 --out D
#   drake-us segment train --data D --model ofunet --config drake_us/segmentation/configs/shipped.yaml --out ofunet.pt
#   drake-us segment train --data D --model unet   --config drake_us/segmentation/configs/shipped.yaml --out unet.pt
# Both networks: the same frames, order, augmentation (the defaults, the dynamic-range and gain
# offset included) and schedule (one seed). 5 epochs over all 5400 training frames: 33 min for
# the OF-UNet and 21 min for the U-Net, side by side on the 2-core machine (one thread each).
train:
  epochs: 5
  max_frames: 0
  batch_size: 16
  threads: 1        # the two trainings ran side by side on the 2-core machine
  val_frames: 300
