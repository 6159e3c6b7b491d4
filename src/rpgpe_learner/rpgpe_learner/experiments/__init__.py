"""``rpgpe reproduce`` and ``rpgpe evaluate``: the paper's experiments and the project's
investigations, one module each, on one protocol (registered criteria, tuning and evaluation
seeds, the tables each prints)."""
