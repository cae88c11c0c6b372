"""The master ↔ slave link: the packets and their compiled codec (``_packet_kernel.cpp``) and the UDP
transport. May import ``robots`` only: the control loop sees the link through its ``poll``/``send``."""
