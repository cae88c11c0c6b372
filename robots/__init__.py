"""Robot descriptions and what every stage shares: models, limits, configurations, obstacles, the
device interfaces and errors; the drivers of real devices in ``robots.devices``, the shared numerics
(3×3 algebra, quaternions, rotation checks) in ``robots.numerics``. Imports nothing of the package
above it."""
