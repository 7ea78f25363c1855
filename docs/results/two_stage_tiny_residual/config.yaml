name: two_stage-tiny
model:
  variant: two_layer
  width: 0.125
  use_memory: true
  use_pose_features: true
  use_depth_features: true
  memory_query: prev_second_layer
  memory_capacity: 7
  memory_temperature: 1.0
  reduce_channels: 256
  hidden_channels: 256
  second_hidden_channels: 256
  fusion_channels: 256
  kernel_size: 3
  first_layer_skip: true
  second_layer_residual: true
  depth_layers: 18
  pose_init: /tmp/pretrain/tiny.pt
data:
  source: synthetic
  snippet_length: 7
  stage2_snippets: 16
  height: 64
  width: 128
  augment: true
  stride: 3
  batch_size: 2
  num_workers: 0
loss:
  alpha: 0.85
  norm: l2
  smoothness_weight: 0.001
  cycle_weight: 0.001
  automask: true
  automask_from_step: 300
  min_depth: 0.1
  max_depth: 100.0
  use_abs_appearance: true
  use_cycle: true
  scales: 4
optim:
  lr: 0.0005
  lr_drop_epoch: 8
  lr_drop_factor: 0.1
  epochs: 10
  steps_per_epoch: 150
  gradient_clip: null
  seed: 0
stage2:
  enabled: true
  snippets: 16
  truncate_every: null
  lr: 0.0002
  lr_drop_epoch: 8
  lr_drop_factor: 0.1
  epochs: 10
  steps_per_epoch: 40
