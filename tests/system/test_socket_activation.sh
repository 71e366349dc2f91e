#!/bin/sh
# Socket activation: systemd-socket-activate --datagram binds a UDP port and
# hands it to retargetd (LISTEN_FDS / LISTEN_PID, as retargetd.socket does);
# the daemon must serve on that port and not bind its own --listen address.
# usage: test_socket_activation.sh RETARGETD PROBE RETARGETCTL
set -u
RD=$1 PROBE=$2 CTL=$3
command -v systemd-socket-activate >/dev/null 2>&1 || { echo "skip: no systemd-socket-activate"; exit 77; }
command -v python3 >/dev/null 2>&1 || { echo "skip: no python3"; exit 77; }
tmp=$(mktemp -d)
pid=""
cleanup() { [ -n "$pid" ] && kill "$pid" 2>/dev/null; wait 2>/dev/null; rm -rf "$tmp"; }
trap cleanup EXIT
fail=0
ok() { echo "ok   $1"; }
bad() { echo "FAIL $1"; fail=1; }
freeport() { python3 -c 'import socket; s=socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
P=$(freeport) Q=$(freeport)
printf '[daemon]\nlog_level = info\n' >"$tmp/retargetd.conf"

systemd-socket-activate --datagram -l "127.0.0.1:$P" \
  "$RD" --config "$tmp/retargetd.conf" --listen "127.0.0.1:$Q" --control "$tmp/control" \
  >"$tmp/log" 2>&1 &
pid=$!
# the daemon may only be started by the first datagram: ask until it answers
answered=0
i=0
while [ $i -lt 50 ]; do
  if "$PROBE" "$P" 1000 >/dev/null; then answered=1; break; fi
  sleep 0.2; i=$((i + 1))  # not bound yet (ICMP refused: the probe returns at once)
done
[ $answered = 1 ] && ok "the activated port $P answers (Subscribe -> Cookie)" || bad "no Cookie on the activated port $P"
"$PROBE" "$Q" 300 >/dev/null && bad "the --listen port $Q answers too" || ok "the --listen port $Q is not bound"
grep -q "socket activation" "$tmp/log" && ok "the log says the socket came from systemd" || bad "no 'socket activation' in the log"
"$CTL" --control "$tmp/control" status >"$tmp/status" 2>&1 && ok "retargetctl status answers" || bad "retargetctl status failed"
kill -TERM "$pid"
i=0; while kill -0 "$pid" 2>/dev/null && [ $i -lt 50 ]; do sleep 0.1; i=$((i + 1)); done
if kill -0 "$pid" 2>/dev/null; then bad "still running 5 s after SIGTERM"; else wait "$pid"; rc=$?; [ $rc = 0 ] && ok "SIGTERM: exit 0" || bad "SIGTERM: exit $rc"; fi
pid=""

# LISTEN_FDS naming a descriptor that is not a datagram socket: refused
LISTEN_FDS=1 LISTEN_PID=$$ sh -c 'exec 3</dev/null; LISTEN_PID=$$ exec "$@"' sh \
  "$RD" --config "$tmp/retargetd.conf" --listen "127.0.0.1:$Q" --control "$tmp/control2" >"$tmp/log2" 2>&1 &
p2=$!
i=0; while kill -0 "$p2" 2>/dev/null && [ $i -lt 50 ]; do sleep 0.1; i=$((i + 1)); done
if kill -0 "$p2" 2>/dev/null; then kill "$p2"; bad "a non-socket LISTEN_FDS was accepted"; else
  wait "$p2"; rc=$?; [ $rc = 1 ] && grep -q "none a datagram socket" "$tmp/log2" && ok "a non-socket descriptor from LISTEN_FDS: exit 1" || { bad "non-socket LISTEN_FDS: exit $rc"; cat "$tmp/log2"; }
fi
[ $fail = 0 ] || { echo "--- daemon log"; cat "$tmp/log"; }
exit $fail
