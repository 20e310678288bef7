name: vanilla-full-f1
method: vanilla
set:
  iterations: 10
  model.future: 1
  model.max_batches_per_epoch: 0
