"""The CiA 406 node twin, served by `percept sim` behind its slcan adapter, read by an
independent CANopen master (the `canopen` package's RemoteNode) in another process, as a
commissioning tool would read a real encoder."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

from tests.e2e.procs import Proc

SIM = """
[sim]
link_dir = "{dir}"

[[device]]
name = "encoder"
kind = "canopen_encoder"
interface = "slcan"
node_id = 5
twin = true
"""

MASTER = r"""
import json, sys, threading, canopen
port = sys.argv[1]
net = canopen.Network()
net.NOTIFIER_CYCLE = 0.05
net.connect(interface="slcan", channel=port, bitrate=500000, sleep_after_open=0)
node = net.add_node(5, canopen.ObjectDictionary())
out = {}
booted = threading.Event()
net.subscribe(0x705, lambda cob, data, ts: data[:1] == b"\x00" and booted.set())
node.nmt.send_command(0x82)
out["boot_up"] = booted.wait(3.0)
out["device_type"] = int.from_bytes(node.sdo.upload(0x1000, 0), "little")
out["steps_per_rev"] = int.from_bytes(node.sdo.upload(0x6001, 0), "little")
out["total_range"] = int.from_bytes(node.sdo.upload(0x6002, 0), "little")
try:
    node.sdo.download(0x6004, 0, (1).to_bytes(4, "little"))
    out["abort"] = None
except canopen.SdoAbortedError as exc:
    out["abort"] = exc.code
node.sdo.download(0x1800, 5, (10).to_bytes(2, "little"))
pdos = []
got = threading.Event()
def on_pdo(cob, data, ts):
    pdos.append(int.from_bytes(data[:4], "little"))
    if len(pdos) >= 20:
        got.set()
net.subscribe(0x185, on_pdo)
node.nmt.send_command(0x01)
out["pdos"] = got.wait(5.0)
out["positions"] = pdos[:20]
node.nmt.send_command(0x80)
net.disconnect()
print(json.dumps(out))
"""


def test_an_independent_canopen_master_reads_the_twin(tmp_path):
    (tmp_path / "sim.toml").write_text(SIM.format(dir=tmp_path / "dev"))
    sim = Proc("sim", "--config", str(tmp_path / "sim.toml"), stdin=True)
    try:
        port = sim.json_line(timeout=20)["port"]
        done = subprocess.run([sys.executable, "-c", MASTER, port], capture_output=True,
                              text=True, timeout=60)
        assert done.returncode == 0, done.stderr
        out = json.loads(done.stdout.strip().splitlines()[-1])
        assert out["boot_up"] is True
        assert out["device_type"] & 0xFFFF == 406
        assert out["steps_per_rev"] == 8192 and out["total_range"] == 0x2000000
        assert out["abort"] == 0x06010002            # position is read-only
        assert out["pdos"] is True
        positions = out["positions"]
        assert all(0 <= p < 0x2000000 for p in positions)
        assert positions == sorted(positions) or max(positions) - min(positions) > 0x1000000
    finally:
        sim.stop(signal.SIGTERM)
        sim.close()
