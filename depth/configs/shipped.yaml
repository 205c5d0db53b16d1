# The recipe of the shipped depth weights (pipeline/weights/depth.pt), as tools/train_demo_weights.py trains
# them on the synthetic world: Monodepth with a ResNet-18 encoder, the photometric loss at full resolution,
# Adam at 3e-4 with a warm-up + cosine rate, 16 epochs of 200 steps at 320 x 96. Keys: advo.depth.train's
# DepthTrainConfig (`advo depth train --set train.KEY=VALUE`); every other key keeps the code's default.
model:
  encoder: resnet18
loss:
  full_resolution: true
width: 320
height: 96
epochs: 16
max_steps_per_epoch: 200
lr: 3.0e-4
lr_schedule: cosine
num_workers: 1
