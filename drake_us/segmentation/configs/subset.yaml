# The width comparison in the README (default width; wide_subset.yaml is the wide one): both widths on the same 480-frame subset (60 steps of 8) for the same
# number of steps (the wide network is too slow to train fully on 2 CPU cores).
train:
  epochs: 1
  max_frames: 480
  batch_size: 8
  threads: 1
  val_frames: 300
