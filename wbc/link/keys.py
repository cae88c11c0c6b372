"""Where a link's shared key may come from, and when a link may run without one (fail closed).

A key comes from a file (``--key-file``, its content less one trailing newline) or from the environment
variable ``WBC_TELEOP_KEY``, never from the command line, where every user of the machine can read it
(``ps``). An empty key is an error, not "no key"; a key shorter than ``MIN_KEY_SIZE`` bytes is an error.
Without a key an end may only bind or talk to loopback, unless the user says ``--insecure``, and is
then warned. Every refusal is a :class:`LinkConfigError` whose message is one line.
"""

from __future__ import annotations

import ipaddress
import os
import socket
from pathlib import Path

from robots.errors import ConfigurationError
from wbc.link.packets import MIN_KEY_SIZE

KEY_ENV = "WBC_TELEOP_KEY"


class LinkConfigError(ConfigurationError):
    """A link set-up the program refuses; the message is one line for the user."""


def refuse_key_argument() -> None:
    """``--key`` is kept parseable so that old command lines fail with a pointer, not a usage dump."""
    raise LinkConfigError(
        f"--key is refused: a key on the command line is visible to every user in `ps`; "
        f"put it in a file and pass --key-file PATH, or set ${KEY_ENV}"
    )


def load_key(key_file: Path | None, environ: dict[str, str] | None = None) -> bytes | None:
    """The shared key from ``key_file`` (preferred) or ``$WBC_TELEOP_KEY``; None when neither is given."""
    environ = os.environ if environ is None else environ
    if key_file is not None:
        try:
            data = Path(key_file).read_bytes()
        except OSError as error:
            raise LinkConfigError(f"--key-file {key_file}: cannot read it ({error.strerror})") from None
        source = f"--key-file {key_file}"
        key = data[:-2] if data.endswith(b"\r\n") else data[:-1] if data.endswith(b"\n") else data
    elif KEY_ENV in environ:
        source, key = f"${KEY_ENV}", environ[KEY_ENV].encode()
    else:
        return None
    if not key:
        raise LinkConfigError(
            f"{source} is empty: give a key of at least {MIN_KEY_SIZE} bytes, or none at all"
        )
    if len(key) < MIN_KEY_SIZE:
        raise LinkConfigError(f"{source} holds {len(key)} bytes: a key needs at least {MIN_KEY_SIZE}")
    return key


def is_loopback(host: str) -> bool:
    """True when ``host`` (a name or address) resolves only to loopback addresses."""
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    return bool(infos) and all(ipaddress.ip_address(info[4][0]).is_loopback for info in infos)


def check_exposure(where: str, host: str, key: bytes | None, insecure: bool) -> str | None:
    """Refuse an unkeyed end on a non-loopback ``host`` unless ``insecure``; return the warning to print
    when ``insecure`` lets it through (None when nothing needs saying). ``where`` names the option."""
    if key is not None or is_loopback(host):
        return None
    if not insecure:
        raise LinkConfigError(
            f"{where} {host} is not loopback and there is no key: anyone who can reach it could drive "
            f"the arm; give a key (--key-file or ${KEY_ENV}), or say --insecure"
        )
    return f"teleop: warning: {where} {host} without a key (--insecure): packets are not authenticated"
