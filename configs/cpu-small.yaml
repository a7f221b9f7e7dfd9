# A scaled-down network for a 2-core CPU: the 250-pixel crop halved to 125x125, narrower layers
# (same code as the paper's network). Trains a useful model in minutes.
# warpick-train fit --config configs/cpu-small.yaml --data.paths '[runs/*.mcap]'
seed_everything: 0
trainer:
  max_epochs: 15
  accelerator: cpu
  devices: 1
  default_root_dir: out/train/cpu-small
  log_every_n_steps: 10
  logger:
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: out/train/cpu-small, name: csv}
    - class_path: lightning.pytorch.loggers.TensorBoardLogger
      init_args: {save_dir: out/train/cpu-small, name: tensorboard}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args: {monitor: val/f1, mode: max, save_top_k: 1, save_last: true, filename: "best-{epoch}-{val/f1:.3f}",
                  auto_insert_metric_name: false}
model:
  kernels: [8, 5, 3, 3]
  strides: [2, 1, 1, 1]
  paddings: [0, 0, 0, 1]
  channels: [16, 32, 32, 32]
  fc: 256
  dropout: 0.5
  lr: 0.001
  optimizer: adam
  scheduler: cosine
data:
  paths: []
  batch_size: 64
  val_fraction: 0.1
  balance: subsample
  augment: 4
  crop_px: 250
  input_px: 125
  depth_scale_m: 0.05
