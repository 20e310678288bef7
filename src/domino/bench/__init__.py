"""Speed benchmarks of the library's own parts (envs, planning)."""
