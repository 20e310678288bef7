name: vanilla-full
method: vanilla
set:
  model.max_batches_per_epoch: 0
