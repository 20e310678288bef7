name: vanilla-holdout
method: vanilla
set:
  model.holdout_fraction: 0.1
  model.max_batches_per_epoch: 0
