# `make demo`'s training: the CPU-small network (configs/cpu-small.yaml) for a few epochs on the demo's
# small data set, with the best checkpoint at a fixed path (out/demo/train/best.ckpt) for `warpick export`.
# warpick-train fit --config configs/demo.yaml --data.paths '[out/demo/train-w*.mcap]' --data.test_paths '[out/demo/test-w*.mcap]'
seed_everything: 0
trainer:
  max_epochs: 8
  accelerator: cpu
  devices: 1
  default_root_dir: out/demo/train
  log_every_n_steps: 10
  logger:
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: out/demo/train, name: csv}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args: {dirpath: out/demo/train, filename: best, monitor: val/f1, mode: max, save_top_k: 1,
                  enable_version_counter: false}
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
