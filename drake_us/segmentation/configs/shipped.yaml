# The settings that trained the shipped weights (drake_us/segmentation/weights/*.pt):
#   drake-us dataset --volunteers V1 V2 V3 V4 --sweeps 5 --elbow-sweeps 2 --frames 300 --out D
#   drake-us segment train --data D --model ofunet --config drake_us/segmentation/configs/shipped.yaml --out ofunet.pt
#   drake-us segment train --data D --model unet   --config drake_us/segmentation/configs/shipped.yaml --out unet.pt
# Both networks: the same frames, order, augmentation and schedule (one seed). 5 epochs over all
# 6480 training frames (2025 steps: 20 sweeps along the radial artery and 8 from the elbow, over
# the bifurcation), with another scanner's dynamic range and dB gain among the augmentations:
# 38 min (OF-UNet) and 28 min (U-Net) side by side, one thread each, on the 2-core machine.
train:
  epochs: 5
  max_frames: 0
  batch_size: 16
  threads: 1        # the two trainings ran side by side on the 2-core machine
  val_frames: 300
  dynamic_range_ratio_range: [0.75, 1.33]
  gain_offset_range: [-0.15, 0.1]
