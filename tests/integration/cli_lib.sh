# Shared by test_cli.sh and test_dist_cli.sh (sourced): check helpers,
# retargetctl counters, and one retargetd at a time on a free loopback
# port. The sourcing script sets rd, ctl, tool and tmp, and fails=0,
# dpid= before it calls any of these; port is set by start_daemon.

ok() { echo "ok   $*"; }
bad() { echo "FAIL $*"; fails=$((fails + 1)); }
check() { # CONDITION DESCRIPTION
  if eval "$1"; then ok "$2"; else bad "$2 [$1]"; fi
}
counter() { "$ctl" --control "$tmp/control" counters | awk -v k="$1" '$1 == k { print $2 }'; }
lines() { [ -f "$1" ] && grep -c . "$1" || echo 0; }
# served STREAM SENT [JSONL]: the daemon took every frame in, published
# every frame it did not replace by a newer one (overrun: only when the
# machine stalls it for more than a frame period, which a loaded machine
# decides, so not capped: under ASan beside other builds 25 of 241 were
# measured), dropped nothing for any other reason, and the subscriber got
# every pose published
served() {
  local s=$1 n=$2 j=${3:-} in out ov other
  in=$(counter stream.$s.frames_in) out=$(counter stream.$s.frames_out)
  ov=$(counter stream.$s.drop.overrun)
  other=$("$ctl" --control "$tmp/control" counters | grep "^stream\.$s\.drop\." |
    grep -v overrun | awk '{ t += $2 } END { print t + 0 }')
  [ "${in:-0}" -eq "$n" ] && [ $((out + ov)) -eq "$in" ] &&
    [ "$other" -eq 0 ] && { [ -z "$j" ] || [ "$(lines "$j")" -eq "$out" ]; }
}

show() { # STREAM: its counters on one line, for the log
  echo "# $1: $("$ctl" --control "$tmp/control" counters | grep "^stream\.$1\." | grep -v ' 0$' |
    sed "s/^stream\.$1\.//" | tr '\n' ' ')"
}

# start_daemon ARGS...: the config file is empty unless the sourcing script
# sets daemon_conf (the file's text, e.g. a [daemon] section)
start_daemon() {
  port=$("$tool" port)
  printf '%s' "${daemon_conf:-}" > "$tmp/empty.conf"
  "$rd" --config "$tmp/empty.conf" --listen "127.0.0.1:$port" --control "$tmp/control" "$@" \
    2>> "$tmp/retargetd.log" &
  dpid=$!
  # its control socket, 60 s at most (a sanitized build on a loaded machine)
  for _ in $(seq 1200); do
    [ -S "$tmp/control" ] && return 0
    kill -0 "$dpid" 2>/dev/null || break
    sleep 0.05
  done
  bad "retargetd did not start"; cat "$tmp/retargetd.log"; exit 1
}

# subscribed N: wait until the daemon has taken N subscriptions in all
# (subscribers_total; read it before starting the subscribers), so that a
# sender started then is seen from its first frame; 60 s at most
subscribed() {
  for _ in $(seq 1200); do
    [ "$(counter subscribers_total)" -ge "$1" ] && return 0
    sleep 0.05
  done
  bad "the daemon did not take $1 subscriptions in 60 s"
}

stop_daemon() {
  kill -TERM "$dpid"; wait "$dpid"; local rc=$?; dpid=
  check "[ $rc -eq 0 ]" "retargetd stops cleanly on SIGTERM (exit $rc)"
  check "[ ! -e $tmp/control ]" "the control socket is removed"
}
