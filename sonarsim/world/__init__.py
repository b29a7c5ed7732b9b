"""What lies on the seabed and where: targets and their resting poses, terrain and user
heightmaps, the difficulty presets and the scene draw (``scene``), scenario files (``scenario``)
and the survey's place on the Earth (``geodesy``). May import ``sonarsim.core`` and
``sonarsim.physics``.
"""
