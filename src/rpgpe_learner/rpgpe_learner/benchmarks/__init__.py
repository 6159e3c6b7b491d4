"""``rpgpe bench`` and ``rpgpe soak``: speed against the targets, and long-run health."""
