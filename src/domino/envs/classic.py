"""Classic-control envs with their own numpy dynamics: CartPole swing-up (f, l) and Pendulum (m, l)."""
