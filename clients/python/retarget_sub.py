#!/usr/bin/python3
"""retarget_sub.py: a minimal retargetd subscriber in Python.

Subscribes to retargetd (proto/PROTOCOL.md), echoes its cookie, keeps the
subscription alive with heartbeats, reassembles the target skeletons and
poses that were split by joint range, checks the skeleton hash, and prints
one line per pose.

Needs Debian's python3-protobuf and the module protoc generates from
proto/retarget.proto (Debian's protobuf-compiler):

    protoc --python_out=DIR -Iproto proto/retarget.proto

The CMake build does that into build/clients/python/; this script looks
for retarget_pb2.py in $RETARGET_PB2_DIR, next to itself and in
build/clients/python/, and otherwise runs protoc itself into a temporary
directory.

    python3 clients/python/retarget_sub.py [--from HOST:PORT] [--stream NAME]
                                           [--count N] [--timeout S]
"""
import argparse
import atexit
import glob
import os
import select
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
VERSION = 1
SUBSCRIBE_MIN = 64          # every Subscribe datagram is at least this
MAX_DATAGRAM = 1472


def import_pb2():
    """Find or generate retarget_pb2 and import it."""
    try:
        import google.protobuf  # noqa: F401
    except ImportError:
        sys.exit("retarget_sub.py: the Python protobuf module is missing: "
                 "apt install python3-protobuf (and run with /usr/bin/python3)")
    dirs = [os.environ.get("RETARGET_PB2_DIR"), HERE,
            os.path.join(ROOT, "build", "clients", "python")]
    dirs += sorted(glob.glob(os.path.join(ROOT, "build*", "clients", "python")))
    for d in dirs:
        if d and os.path.exists(os.path.join(d, "retarget_pb2.py")):
            sys.path.insert(0, d)
            break
    else:
        proto = os.path.join(ROOT, "proto", "retarget.proto")
        protoc = shutil.which("protoc")
        if not protoc or not os.path.exists(proto):
            sys.exit("retarget_sub.py: retarget_pb2.py not found and cannot be made: "
                     "apt install protobuf-compiler, then "
                     "protoc --python_out=DIR -Iproto proto/retarget.proto and set "
                     "RETARGET_PB2_DIR=DIR")
        d = tempfile.mkdtemp(prefix="retarget_pb2.")
        atexit.register(shutil.rmtree, d, True)
        subprocess.run([protoc, "--python_out=" + d, "-I" + os.path.dirname(proto), proto],
                       check=True)
        sys.path.insert(0, d)
    import retarget_pb2
    return retarget_pb2


pb = import_pb2()


def skeleton_hash(joints):
    """FNV-1a 32 of (name, 0, parent int32 LE, ox oy oz float32 LE) per
    joint; -0 hashed as +0 (PROTOCOL.md section 7)."""
    h = 0x811c9dc5
    for j in joints:
        data = j.name.encode() + b"\0" + struct.pack("<i", j.parent)
        data += struct.pack("<fff", *[(v if v != 0 else 0.0) for v in (j.ox, j.oy, j.oz)])
        for b in data:
            h = ((h ^ b) * 0x01000193) & 0xffffffff
    return h


class Message:
    """One message being reassembled from parts split by joint range."""

    def __init__(self, key, njoints):
        self.key = key
        self.njoints = njoints
        self.parts = {}          # first joint -> part

    def add(self, first, count, part):
        """Returns True when every joint is there."""
        if first not in self.parts:
            self.parts[first] = (count, part)
        have = sum(c for c, _ in self.parts.values())
        return have >= self.njoints

    def ordered(self):
        return [self.parts[f][1] for f in sorted(self.parts)]


class Subscriber:
    def __init__(self, host, port, streams, content):
        self.sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET,
                                  socket.SOCK_DGRAM)
        self.sock.connect((host, port))
        self.streams = streams
        self.content = content
        self.cookie = 0
        self.heartbeat_ms = 3000
        self.next_subscribe = 0.0
        self.targets = {}        # stream -> {"hash", "names", ...}
        self.target_msg = {}     # stream -> Message being reassembled
        self.pose_msg = {}       # stream -> Message being reassembled
        self.last_seq = {}       # stream -> (session, sequence) of the last pose
        self.want_targets = False

    def subscribe(self, resend=False):
        pkt = pb.Packet(version=VERSION)
        sub = pkt.subscribe
        sub.streams.extend(self.streams)
        sub.content = self.content
        sub.cookie = self.cookie
        sub.client_version = VERSION
        sub.resend_targets = resend and self.cookie != 0
        data = pkt.SerializeToString()
        if len(data) < SUBSCRIBE_MIN:       # pad: no amplification
            sub.padding = bytes(SUBSCRIBE_MIN - len(data))
            data = pkt.SerializeToString()
        try:
            self.sock.send(data)
        except ConnectionRefusedError:
            pass                            # no daemon yet: try again later
        period = self.heartbeat_ms / 3000.0 if self.cookie else 1.0
        self.next_subscribe = time.monotonic() + period

    def unsubscribe(self):
        if self.cookie:
            pkt = pb.Packet(version=VERSION)
            pkt.unsubscribe.cookie = self.cookie
            try:
                self.sock.send(pkt.SerializeToString())
            except OSError:
                pass

    def on_target(self, t):
        m = self.target_msg.get(t.stream)
        if m is None or m.key != t.skeleton_hash:
            m = self.target_msg[t.stream] = Message(t.skeleton_hash, t.njoints)
        if not m.add(t.first, len(t.joints), t):
            return
        del self.target_msg[t.stream]
        joints, orders = [], []
        for part in m.ordered():
            joints.extend(part.joints)
            orders.extend(part.rotation_order)
        if skeleton_hash(joints) != t.skeleton_hash:
            print("retarget_sub.py: %s: target skeleton hash mismatch, dropped" % t.stream,
                  file=sys.stderr)
            return
        self.targets[t.stream] = {"hash": t.skeleton_hash, "names": [j.name for j in joints],
                                  "units": pb.Units.Name(t.units), "orders": orders}
        print("target %s: %d joints (%s), root %s" % (t.stream, len(joints),
              pb.Units.Name(t.units), joints[0].name), flush=True)

    def on_pose(self, p, now_ns):
        key = (p.session, p.sequence)
        last = self.last_seq.get(p.stream)
        if last and last[0] == p.session and p.sequence <= last[1]:
            return None                     # late or duplicate
        m = self.pose_msg.get(p.stream)
        if m is None or m.key != key:
            if m is not None and m.key[0] == p.session and p.sequence < m.key[1]:
                return None                 # a part of an older pose
            m = self.pose_msg[p.stream] = Message(key, p.njoints)
        count = max(len(p.rotations) // 4, len(p.positions) // 3)
        if not m.add(p.first, count, p):
            return None
        del self.pose_msg[p.stream]
        self.last_seq[p.stream] = key
        rotations, positions = [], []
        for part in m.ordered():
            rotations.extend(part.rotations)
            positions.extend(part.positions)
        target = self.targets.get(p.stream)
        if not target or target["hash"] != p.skeleton_hash:
            self.want_targets = True
        return {"stream": p.stream, "sequence": p.sequence, "njoints": p.njoints,
                "root": (p.root_x, p.root_y, p.root_z),
                "rotations": [rotations[i:i + 4] for i in range(0, len(rotations), 4)],
                "positions": [positions[i:i + 3] for i in range(0, len(positions), 3)],
                "latency_ms": (now_ns - p.publish_ns) / 1e6,
                "solve_us": p.solver.solve_us, "iterations": p.solver.iterations,
                "target": target}

    def run(self, count, timeout):
        self.subscribe()
        got, last_pose = 0, time.monotonic()
        while count is None or got < count:
            now = time.monotonic()
            if timeout and now - last_pose > timeout:
                print("retarget_sub.py: no pose for %g s" % timeout, file=sys.stderr)
                return 1 if got == 0 else 0
            if now >= self.next_subscribe:
                self.subscribe(resend=self.want_targets)
                self.want_targets = False
            wait = max(0.0, min(self.next_subscribe - now, 0.2))
            if not select.select([self.sock], [], [], wait)[0]:
                continue
            try:
                data = self.sock.recv(MAX_DATAGRAM + 1)
            except ConnectionRefusedError:
                self.next_subscribe = min(self.next_subscribe, time.monotonic() + 0.2)
                continue
            now_ns = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
            pkt = pb.Packet()
            try:
                pkt.ParseFromString(data)
            except Exception:
                continue                    # not a Packet: drop it
            if len(data) > MAX_DATAGRAM or pkt.version != VERSION:
                continue
            body = pkt.WhichOneof("body")
            if body == "cookie":
                self.cookie = pkt.cookie.cookie
                self.heartbeat_ms = pkt.cookie.heartbeat_ms or 3000
                self.subscribe()            # echo it at once
                print("subscribed (heartbeat %d ms)" % self.heartbeat_ms, flush=True)
            elif body == "target":
                self.on_target(pkt.target)
            elif body == "pose":
                pose = self.on_pose(pkt.pose, now_ns)
                if pose:
                    got += 1
                    last_pose = time.monotonic()
                    self.print_pose(pose)
            elif body == "error":
                print("daemon error %s: %s" % (pb.Error.Code.Name(pkt.error.code),
                      pkt.error.message), file=sys.stderr)
                if pkt.error.code == pb.Error.TOO_MANY_SUBSCRIBERS:
                    return 1
        return 0

    @staticmethod
    def print_pose(p):
        line = "%s #%d: %d joints, root (%.3f, %.3f, %.3f), %d iterations %.0f us, " \
               "latency %.3f ms" % (p["stream"], p["sequence"], p["njoints"], *p["root"],
                                    p["iterations"], p["solve_us"], p["latency_ms"])
        if p["rotations"] and p["target"]:
            w, x, y, z = p["rotations"][0]
            line += ", %s q=(%.3f %.3f %.3f %.3f)" % (p["target"]["names"][0], w, x, y, z)
        print(line, flush=True)


def main():
    ap = argparse.ArgumentParser(description="Subscribe to retargetd and print poses.")
    ap.add_argument("--from", dest="addr", default="127.0.0.1:7650", metavar="HOST:PORT",
                    help="the daemon (default 127.0.0.1:7650)")
    ap.add_argument("--stream", action="append", default=[], metavar="NAME",
                    help="stream to subscribe to (repeatable; default: all)")
    ap.add_argument("--content", choices=["rotations", "positions", "both"], default="both")
    ap.add_argument("--count", type=int, metavar="N", help="stop after N poses")
    ap.add_argument("--timeout", type=float, metavar="S",
                    help="stop when no pose has come for S seconds")
    a = ap.parse_args()
    host, _, port = a.addr.rpartition(":")
    if host.startswith("["):
        host = host[1:-1]
    try:
        port = int(port)
        if not 0 < port < 65536:
            raise ValueError
    except ValueError:
        ap.error("--from: '%s' is not HOST:PORT" % a.addr)
    content = {"rotations": 1, "positions": 2, "both": 0}[a.content]
    sub = Subscriber(host or "127.0.0.1", port, a.stream, content)
    try:
        rc = sub.run(a.count, a.timeout)
    except KeyboardInterrupt:
        rc = 0
    sub.unsubscribe()
    return rc


if __name__ == "__main__":
    sys.exit(main())
