"""A session between one master and one slave: both ends' fresh nonces, and what they derive.

The handshake (wbc.link.endpoint runs it)::

    master → slave   HELLO    n_m                 (tagged with the shared key K when there is one)
    slave → master   WELCOME  n_m, n_s            (tagged with K; echoes the HELLO's t_send)
    master → slave   MASTER … (session id, tagged with K_s)  the first one confirms the session

with n_m, n_s 16 fresh random bytes each (``os.urandom``), and

    K_s = HMAC-SHA256(K, "wbc-teleop session key" ‖ n_m ‖ n_s)       (keyed links only)
    id  = first 8 bytes of SHA-256("wbc-teleop session id" ‖ n_m ‖ n_s), little-endian, never 0

Every later packet carries ``id`` in its header and, on a keyed link, a tag made with K_s: so a packet
recorded in another session, even with the same K, fails the tag (or, unkeyed, the id), and a packet of
this session cannot be forged without K. The slave confirms a session only when a packet tagged with
K_s arrives, which takes K and the slave's fresh n_s: a replayed HELLO earns a WELCOME and nothing else.
Unkeyed, the id is the only proof, which stops a blind (off-path) forger but not one who sees the
traffic: that is why an unkeyed end may listen only on loopback unless told ``--insecure``.
"""

from __future__ import annotations

import hashlib
import hmac
import os
from dataclasses import dataclass

import numpy as np

from wbc.link.packets import NONCE_SIZE, Kind, PacketCodec

_KEY_LABEL = b"wbc-teleop session key"
_ID_LABEL = b"wbc-teleop session id"


def fresh_nonce() -> np.ndarray:
    """NONCE_SIZE bytes from the operating system's CSPRNG, as a uint8 array."""
    return np.frombuffer(os.urandom(NONCE_SIZE), dtype=np.uint8).copy()


def session_id(master_nonce: np.ndarray, slave_nonce: np.ndarray) -> int:
    """The session id of the module docstring (a u64, never 0)."""
    digest = hashlib.sha256(_ID_LABEL + master_nonce.tobytes() + slave_nonce.tobytes()).digest()
    return int.from_bytes(digest[:8], "little") or 1


def session_key(key: bytes | None, master_nonce: np.ndarray, slave_nonce: np.ndarray) -> bytes | None:
    """K_s of the module docstring, or None on an unkeyed link."""
    if key is None:
        return None
    return hmac.digest(key, _KEY_LABEL + master_nonce.tobytes() + slave_nonce.tobytes(), "sha256")


@dataclass
class Session:
    """One session's identity, codecs and receive state, as one end holds it.

    ``peer`` is the address the session is pinned to (the UDP source of the packet that opened it; a
    constant for transports without addresses). The receive state — the newest accepted sequence
    number, the echo of the peer's newest packet, the clock-offset reference of the ECHO age test and
    the time of the newest accepted packet — starts empty with the session.
    """

    id: int
    master_nonce: np.ndarray
    slave_nonce: np.ndarray
    peer: object
    codecs: dict[Kind, PacketCodec]
    opened: float
    last_seq: int | None = None
    peer_t_send: float = 0.0
    peer_t_received: float | None = None
    offset: float | None = None
    offset_time: float = 0.0
    last_valid: float = -np.inf
    tx_seq: int = 0
    #: The transport receives only from ``peer`` (the slave, while the session is live).
    pinned: bool = False

    @classmethod
    def open(
        cls,
        key: bytes | None,
        master_nonce: np.ndarray,
        slave_nonce: np.ndarray,
        peer: object,
        kinds: tuple[Kind, ...],
        now: float,
    ) -> Session:
        """Derive the id and K_s and build one codec per packet kind the session carries."""
        sid = session_id(master_nonce, slave_nonce)
        k_s = session_key(key, master_nonce, slave_nonce)
        codecs = {kind: PacketCodec(kind, k_s, session=sid) for kind in kinds}
        return cls(sid, master_nonce.copy(), slave_nonce.copy(), peer, codecs, now, last_valid=now)
