name: vanilla-64
method: vanilla
set:
  model.hidden_size: 64
  model.max_batches_per_epoch: 0
