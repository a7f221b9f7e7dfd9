# The paper's network and data (Table I; Sections IV-V): 250x250 crops, paper-size layers,
# failures subsampled to the successes, 6 symmetries per sample (10,800 -> 64,800).
# warpick-train fit --config configs/paper.yaml --data.paths '[runs/*.mcap]'
seed_everything: 0
trainer:
  max_epochs: 30
  accelerator: auto
  devices: 1
  default_root_dir: out/train/paper
  log_every_n_steps: 20
  logger:
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: out/train/paper, name: csv}
    - class_path: lightning.pytorch.loggers.TensorBoardLogger
      init_args: {save_dir: out/train/paper, name: tensorboard}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args: {monitor: val/f1, mode: max, save_top_k: 1, save_last: true, filename: "best-{epoch}-{val/f1:.3f}",
                  auto_insert_metric_name: false}
model:
  kernels: [16, 8, 5, 3]
  strides: [2, 1, 1, 1]
  paddings: [0, 0, 0, 0]
  channels: [32, 64, 64, 64]
  fc: 1024
  dropout: 0.5
  lr: 0.0001
  optimizer: adam
data:
  paths: []
  batch_size: 32
  val_fraction: 0.1
  balance: subsample
  augment: 6
  crop_px: 250
  input_px: 250
  depth_scale_m: 0.05
