# Candidate weights, not shipped (README, Segmentation): better Table I and held-out looks, but in
# the station's centring test (path 4 mm beside the artery, V1 at 140 deg) the track took the
# sister branch at the bifurcation and the artery reached the centre only after 3.1 s (limit 2 s).
#   drake-us segment train --data D --model ofunet --config drake_us/segmentation/configs/candidate.yaml --out ofunet.pt
#   drake-us segment train --data D --model unet   --config drake_us/segmentation/configs/candidate.yaml --out unet.pt
# 5 epochs over all 5400 training frames: 33 min (OF-UNet) and 21 min (U-Net) side by side.
train:
  epochs: 5
  max_frames: 0
  batch_size: 16
  threads: 1
  val_frames: 300
  dynamic_range_ratio_range: [0.75, 1.33]
  gain_offset_range: [-0.15, 0.1]
