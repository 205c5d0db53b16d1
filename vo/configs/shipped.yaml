# The recipe of the shipped AD-VO weights (pipeline/weights/vo.pt), as tools/train_demo_weights.py trains
# them on the disparity cache of the shipped depth net: AD-VO (ad-vo.yaml: attention, skip-ordering) with
# BatchNorm in the conv blocks, targets normalised by their training statistics, time reversal (the net then
# reads pairs both ways), Adam at a peak of 1e-3 with a warm-up + cosine rate, 6 epochs at 320 x 96.
# The script sets data.train (its synthetic slices); every other key keeps its default in vo/train_config.py.
variant: ad-vo
net:
  input: disparity
  attention: true
  input_size: [320, 96]
  norm: batch
skip_ordering: true
normalise_targets: true
time_reversal: true
alpha: 350.0
epochs: 6
batch_size: 8
optim:
  lr: 1.0e-03
  schedule: cosine
data:
  test: []
