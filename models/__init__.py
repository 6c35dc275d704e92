"""MJCF models of the XGO Rider and its scenes (installed as ``xgo_gym.models``).

See ``README.md`` in this folder for the source of every number.
"""
