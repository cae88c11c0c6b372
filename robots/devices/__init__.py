"""Drivers of real devices behind the interfaces of :mod:`robots.interfaces`: the HEBI arm
(``hebi``, through hebi-py) and the Geomagic Touch (``openhaptics``, the HD C API through ctypes)."""
