"""MuJoCo locomotion envs: HalfCheetah, Ant, Hopper, SlimHumanoid and the crippled variants (m, d)."""
