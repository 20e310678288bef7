name: vanilla-full
method: vanilla
set:
  iterations: 10
  model.max_batches_per_epoch: 0
