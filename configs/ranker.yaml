# `make ranker`'s training: the closed-loop benchmark's ranker, the CPU-small network (configs/cpu-small.yaml)
# with crops in the grasp frame, learning rate 5e-4 and 12 epochs, the last epoch's checkpoint at a fixed path
# (out/ranker/train/last.ckpt) for `warpick export --symmetries 4`.
# warpick-train fit --config configs/ranker.yaml --data.paths '[out/ranker/round43-w*.mcap, ...]'
seed_everything: 0
trainer:
  max_epochs: 12
  accelerator: cpu
  devices: 1
  default_root_dir: out/ranker/train
  log_every_n_steps: 10
  logger:
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: out/ranker/train, name: csv}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args: {dirpath: out/ranker/train, save_last: true, save_top_k: 0, enable_version_counter: false}
model:
  kernels: [8, 5, 3, 3]
  strides: [2, 1, 1, 1]
  paddings: [0, 0, 0, 1]
  channels: [16, 32, 32, 32]
  fc: 256
  dropout: 0.5
  lr: 0.0005
  optimizer: adam
  scheduler: cosine
data:
  paths: []
  batch_size: 64
  val_fraction: 0.1
  balance: subsample
  augment: 4
  crop_frame: grasp
  crop_px: 250
  input_px: 125
  depth_scale_m: 0.05
