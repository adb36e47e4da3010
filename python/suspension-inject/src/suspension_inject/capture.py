"""`candump -L` captures kept as a run's artifact, and reading them back."""

from __future__ import annotations

import dataclasses
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

from .dbc import DB, e2e_spec


@dataclasses.dataclass
class Frame:
    t: float
    channel: str
    id: int
    data: bytes

    @property
    def name(self):
        try:
            return DB.get_message_by_frame_id(self.id).name
        except KeyError:
            return None

    def decode(self) -> dict:
        """Physical signals of the frame (enumerations as numbers); {} if unknown id or bad length."""
        try:
            msg = DB.get_message_by_frame_id(self.id)
        except KeyError:
            return {}
        if len(self.data) != msg.length:
            return {}
        return msg.decode(self.data, decode_choices=False)

    def crc_ok(self) -> bool:
        return self.name is not None and e2e_spec(self.id).crc_ok(self.data)


def parse_line(line: str) -> Frame | None:
    parts = line.split()
    if len(parts) < 3 or not parts[0].startswith("("):
        return None
    ident, _, payload = parts[2].partition("#")
    try:
        return Frame(float(parts[0].strip("()")), parts[1], int(ident, 16), bytes.fromhex(payload))
    except ValueError:
        return None


def read_log(path: Path) -> list[Frame]:
    frames = []
    with open(path, encoding="ascii", errors="replace") as f:
        for line in f:
            fr = parse_line(line)
            if fr is not None:
                frames.append(fr)
    return frames


def move_out(src: Path, dst: Path):
    """Moves a local file (tmpfs in the VM) to `dst` (the artifact share) in 1 MiB writes:
    shutil.move's sendfile writes a 9p file a page per round trip through qemu."""
    with open(src, "rb") as i, open(dst, "wb") as o:
        shutil.copyfileobj(i, o, 1 << 20)
    Path(src).unlink()


class Candump:
    """`candump -L <ifaces>` for the life of a test, kept at `path` (an artifact).

    candump writes to a local temporary file (tmpfs in the VM; the 9p artifact share is too slow
    for 2,000 lines/s) with an 8 MiB socket buffer, and the file is moved to `path` on stop.
    """

    def __init__(self, path: Path, interfaces=("vcan0",)):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.interfaces = list(interfaces)
        fd, tmp = tempfile.mkstemp(prefix="candump-", suffix=".log")
        self._tmp = Path(tmp)
        self._out = open(fd, "w")
        self.proc = subprocess.Popen(["candump", "-L", "-r", str(8 << 20), *self.interfaces],
                                     stdout=self._out, stderr=subprocess.PIPE)
        time.sleep(0.3)
        if self.proc.poll() is not None:
            raise RuntimeError(f"candump exited: {self.proc.stderr.read().decode()}")

    def stop(self) -> list[Frame]:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._out.close()
        frames = read_log(self._tmp)  # from the local file: a read over the VM's 9p share is slow
        move_out(self._tmp, self.path)
        return frames
