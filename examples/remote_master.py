"""The master side alone, streaming to a slave on another host (the study's two PCs).

On the slave PC:   teleop slave --backend hebi --listen 0.0.0.0:47000 --remote --key-file ~/.teleop-key
On this PC:        WBC_TELEOP_KEY="$(cat ~/.teleop-key)" python examples/remote_master.py SLAVE:47000 [--sim]

Both ends share a key (at least 16 bytes; the slave reads it from a file, this script from
$WBC_TELEOP_KEY, never from the command line): every packet of the session carries an HMAC, so no
other host can command the arm. ``--remote`` makes both ends judge packet age from round trips (the
two PCs' clocks are not the same clock). Ctrl-C stops cleanly.
"""

import os
import sys

from wbc import load_scenario, run_master

if len(sys.argv) < 2:
    sys.exit(__doc__)
host, _, port = sys.argv[1].rpartition(":")
key = os.environ.get("WBC_TELEOP_KEY", "").encode() or None
if key is None:
    sys.exit("set WBC_TELEOP_KEY (>= 16 characters) on both PCs")
device = "sim" if "--sim" in sys.argv else "touch"
result = run_master(load_scenario(None), (host, int(port)), device=device, key=key, remote=True)
print(result)
