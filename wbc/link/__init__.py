"""The master ↔ slave link: the packets and their compiled codec (``_packet_kernel.cpp``), the
sessions (``handshake``, ``endpoint``), the keys and when a link may go without one (``keys``), and the
transports, UDP (``udp``) and Zenoh (``zenoh_link``). May import ``robots`` only: the control loop sees
the link through its ``poll``/``send``."""
