"""The simulated world: the MuJoCo twin of the arm on its table (a backend like the HEBI one), the
simulated Touch and its scripted operator (a device like the real one), network impairments, offscreen
rendering and the scenario files. Imports ``robots`` only."""
