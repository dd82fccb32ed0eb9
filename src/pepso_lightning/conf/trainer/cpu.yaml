# The demo's budget: 16 epochs on the CPU.
defaults:
  - /schema/trainer@_here_
  - _self_
accelerator: cpu
devices: 1
max_epochs: 16
deterministic: true
log_every_n_steps: 10
