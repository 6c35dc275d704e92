"""The task catalogue: one TOML file per registered environment id (installed as ``xgo_gym.tasks``).

Each file declares an id, its episode length, action and command ranges, termination, reward terms
with their weights, and domain randomization. ``xgo_gym/envs/tasks.py`` documents every key.
"""
