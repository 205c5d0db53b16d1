# D-VO without skip-ordering: disparity input, consecutive pairs only, no attention.
# Paper defaults (../shared/ADVO.md): alpha 350, Adam lr 1e-5 halved every 5 epochs, 30 epochs,
# train on 00-07, test on 08-10. Every other key keeps its default in vo/train_config.py (VOTrainConfig).
# For tiny synthetic runs a higher learning rate (e.g. --set optim.lr=1e-4) converges much faster.
variant: d-vo-noso
net:
  input: disparity
  attention: false
  input_size: [320, 96]
skip_ordering: false
alpha: 350.0
epochs: 30
batch_size: 8
optim:
  lr: 1.0e-05
  lr_step_epochs: 5
  lr_gamma: 0.5
data:
  train: ["00", "01", "02", "03", "04", "05", "06", "07"]
  test: ["08", "09", "10"]
