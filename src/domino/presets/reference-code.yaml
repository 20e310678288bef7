description: >
  The released code's values where they differ from the appendix: lr 1e-3, 20 episodes per iteration of
  1000 steps (500 for Hopper, CartPole and Pendulum), 10 evaluation episodes per setting on the 2^n
  low/high corner settings of the test split.
model:
  lr: 0.001
collect:
  episodes: 20
  episode_length: reference
  num_envs: 20
eval:
  episodes_per_setting: 10
  episode_length: reference
  settings: corners
