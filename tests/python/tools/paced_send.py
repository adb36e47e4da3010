#!/usr/bin/env python3
"""Send N frames at a fixed rate on an interface (raw socket, schedule-based: frames that fall
due while the process was descheduled leave at once, so the mean rate holds even where
nanosleep is coarse, as in the emulated VM). Payload: 8 bytes, a little-endian sequence number.

    paced_send.py IFACE ID_HEX RATE_HZ N
"""

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from suspension_inject import rawcan  # noqa: E402


def main():
    iface, fid, rate, n = sys.argv[1], int(sys.argv[2], 16), float(sys.argv[3]), int(sys.argv[4])
    s = rawcan.open_raw(iface, filters=[])
    period = 1.0 / rate
    t_next = time.monotonic()
    errors = 0
    for i in range(n):
        now = time.monotonic()
        if t_next > now:
            time.sleep(t_next - now)
        try:
            s.send(rawcan.pack(fid, i.to_bytes(8, "little")))
        except OSError:
            errors += 1
        t_next += period
    print(f"paced_send {iface} {fid:03X}: {n} frames, {errors} send errors", file=sys.stderr)


if __name__ == "__main__":
    main()
