name: vanilla-h30
method: vanilla
set:
  model.max_batches_per_epoch: 0
