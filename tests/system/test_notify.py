#!/usr/bin/env python3
"""The systemd notify protocol, against a datagram socket given as
NOTIFY_SOCKET (what systemd does for Type=notify):

  - READY=1 arrives, and when it does the UDP port answers (a Subscribe gets
    a Cookie); a daemon that cannot bind its port never says READY=1
  - STATUS= lines with streams, subscribers and drops
  - WATCHDOG_USEC / WATCHDOG_PID: WATCHDOG=1 at about twice the rate of the
    interval (counted over a generous window); none when WATCHDOG_PID names
    another process
  - SIGHUP: RELOADING=1 then READY=1
  - SIGTERM: STOPPING=1 and exit status 0

usage: test_notify.py RETARGETD PROBE
"""
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time

RETARGETD, PROBE = sys.argv[1], sys.argv[2]
# Under AddressSanitizer mlockall would try to lock its terabytes of shadow
# memory: the sanitizer build leaves that knob out.
SANITIZED = os.environ.get("RD_SANITIZE") == "1"
failures = []


def check(cond, what):
    print(("ok   " if cond else "FAIL ") + what, flush=True)
    if not cond:
        failures.append(what)


def free_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def probe(port, timeout_ms=1000):
    return subprocess.run([PROBE, str(port), str(timeout_ms)],
                          stdout=subprocess.DEVNULL).returncode == 0


class Daemon:
    def __init__(self, tmp, port, wd_usec=None, wd_self=True, tag="d", extra=()):
        self.path = os.path.join(tmp, tag + ".notify")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.log = open(os.path.join(tmp, tag + ".log"), "w+")
        env = dict(os.environ)
        env["NOTIFY_SOCKET"] = self.path
        for k in ("WATCHDOG_USEC", "WATCHDOG_PID", "LISTEN_FDS", "LISTEN_PID"):
            env.pop(k, None)
        cmd = [RETARGETD, "--listen", "127.0.0.1:%d" % port,
               "--control", os.path.join(tmp, tag + ".control"),
               "--config", os.path.join(tmp, "retargetd.conf")] + list(extra)
        if wd_usec is not None:
            env["WATCHDOG_USEC"] = str(wd_usec)
            # WATCHDOG_PID must be the daemon's own pid: the shell execs it
            pid = "$$" if wd_self else "1"
            cmd = ["/bin/sh", "-c", 'WATCHDOG_PID=%s exec "$@"' % pid, "sh"] + cmd
        self.proc = subprocess.Popen(cmd, env=env, stdout=self.log, stderr=self.log)
        self.msgs = []  # (time, message)
        self.queue = []  # received, not yet looked at by wait_for

    def recv(self, timeout):
        """Every message within timeout seconds, as a list."""
        out = []
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return out
            self.sock.settimeout(left)
            try:
                m = self.sock.recv(4096).decode()
            except socket.timeout:
                return out
            self.msgs.append((time.monotonic(), m))
            out.append(m)

    def wait_for(self, key, timeout):
        """Receive until a message with the line `key` arrives; returns it
        (messages after it stay queued for the next wait_for), or None
        after timeout seconds."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if not self.queue:
                self.queue = self.recv(min(0.05, max(0.0, end - time.monotonic())))
            while self.queue:
                m = self.queue.pop(0)
                if key in m.split("\n"):
                    return m
            if self.proc.poll() is not None and key not in ("STOPPING=1",):
                return None
        return None

    def close(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.sock.close()
        self.log.seek(0)
        return self.log.read()


with tempfile.TemporaryDirectory() as tmp:
    with open(os.path.join(tmp, "retargetd.conf"), "w") as f:
        f.write("[daemon]\nlog_level = info\n")

    # --- READY only once the port answers; watchdog; STATUS; HUP; TERM
    port = free_port()
    d = Daemon(tmp, port, wd_usec=400000)  # 0.4 s: a ping every 0.2 s
    ready = d.wait_for("READY=1", 10)
    answered = probe(port, 1000)  # asked right after READY=1 arrived
    check(ready is not None, "READY=1 arrives")
    check(answered, "the UDP port answers (Subscribe -> Cookie) once READY=1 has come")
    check(all("READY=1" not in m.split("\n") for _, m in d.msgs[:-1]), "READY=1 is sent once")

    t0 = time.monotonic()
    msgs = d.recv(3.0)
    span = time.monotonic() - t0
    pings = sum(1 for m in msgs if "WATCHDOG=1" in m.split("\n"))
    expect = span / 0.2
    check(expect * 0.4 <= pings <= expect * 2.0,
          "watchdog: %d WATCHDOG=1 in %.1f s at WATCHDOG_USEC=400000 (expected ~%.0f)"
          % (pings, span, expect))
    status = [m for m in msgs if m.startswith("STATUS=") or "\nSTATUS=" in m]
    check(any("streams" in m and "subscribers" in m and "dropped" in m for m in status),
          "STATUS= with streams, subscribers and drops: %r" % (status[-1] if status else None))

    d.proc.send_signal(signal.SIGHUP)
    m = d.wait_for("RELOADING=1", 5)
    check(m is not None and "MONOTONIC_USEC=" in m, "SIGHUP: RELOADING=1 (with MONOTONIC_USEC)")
    check(d.wait_for("READY=1", 5) is not None, "SIGHUP: READY=1 after the reload")
    check(probe(port), "still answering after the reload")

    d.proc.send_signal(signal.SIGTERM)
    check(d.wait_for("STOPPING=1", 5) is not None, "SIGTERM: STOPPING=1")
    try:
        rc = d.proc.wait(10)
    except subprocess.TimeoutExpired:
        rc = None
    check(rc == 0, "SIGTERM: exit status 0 (got %r)" % rc)
    log = d.close()
    check("watchdog" in log, "the log says the watchdog is on")

    # --- WATCHDOG_PID of another process: no watchdog
    port2 = free_port()
    d = Daemon(tmp, port2, wd_usec=200000, wd_self=False, tag="other")
    check(d.wait_for("READY=1", 10) is not None, "other WATCHDOG_PID: READY=1")
    msgs = d.recv(1.0)
    check(not any("WATCHDOG=1" in m.split("\n") for m in msgs),
          "other WATCHDOG_PID: no WATCHDOG=1")
    d.proc.send_signal(signal.SIGTERM)
    d.proc.wait(10)
    d.close()

    # --- a port that cannot be bound: no READY=1, exit status 1
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    d = Daemon(tmp, busy.getsockname()[1], tag="busy")
    try:
        rc = d.proc.wait(10)
    except subprocess.TimeoutExpired:
        rc = None
    d.recv(0.2)
    check(rc == 1, "port in use: exit status 1 (got %r)" % rc)
    check(not any("READY=1" in m.split("\n") for _, m in d.msgs), "port in use: no READY=1")
    d.close()
    busy.close()

    # --- real-time knobs: got or not, each is logged and the daemon serves
    port3 = free_port()
    d = Daemon(tmp, port3, tag="rt", extra=["--cpu-affinity", "0", "--sched-fifo", "10"]
               + ([] if SANITIZED else ["--mlockall"]))
    check(d.wait_for("READY=1", 10) is not None and probe(port3),
          "--cpu-affinity 0 --sched-fifo 10 --mlockall: READY=1 and serving")
    d.proc.send_signal(signal.SIGTERM)
    d.proc.wait(10)
    log = d.close()
    for got, missed in (("pinned to CPUs 0", "cpu affinity 0: could not"),
                        ("SCHED_FIFO priority 10", "SCHED_FIFO 10: could not"),
                        ("memory locked", "mlockall: could not"))[:2 if SANITIZED else 3]:
        check(got in log or missed in log, "logged: %r or %r" % (got, missed))
    bad = subprocess.run([RETARGETD, "--cpu-affinity", "1-0"], capture_output=True)
    check(bad.returncode == 2, "--cpu-affinity 1-0: exit status 2")
    bad = subprocess.run([RETARGETD, "--sched-fifo", "100"], capture_output=True)
    check(bad.returncode == 2, "--sched-fifo 100: exit status 2")

    # --- the same knobs as [daemon] keys; a bad one is a config error
    with open(os.path.join(tmp, "rt.conf"), "w") as f:
        f.write("[daemon]\ncpu_affinity = 0\nsched_fifo = 0\nmlockall = %s\n"
                % ("no" if SANITIZED else "yes"))
    port4 = free_port()
    d = Daemon(tmp, port4, tag="rtconf", extra=["--config", os.path.join(tmp, "rt.conf")])
    check(d.wait_for("READY=1", 10) is not None and probe(port4), "[daemon] real-time keys: serving")
    d.proc.send_signal(signal.SIGTERM)
    d.proc.wait(10)
    log = d.close()
    check(("pinned to CPUs 0" in log or "cpu affinity 0: could not" in log)
          and (SANITIZED or "memory locked" in log or "mlockall: could not" in log)
          and "SCHED_FIFO" not in log,
          "[daemon] cpu_affinity and mlockall applied, sched_fifo = 0 left alone")
    with open(os.path.join(tmp, "bad.conf"), "w") as f:
        f.write("[daemon]\ncpu_affinity = 0,,1\n")
    bad = subprocess.run([RETARGETD, "--config", os.path.join(tmp, "bad.conf")], capture_output=True)
    check(bad.returncode == 2 and b"cpu_affinity" in bad.stderr, "[daemon] cpu_affinity = 0,,1: exit 2")

print("%d failure(s)" % len(failures))
sys.exit(1 if failures else 0)
