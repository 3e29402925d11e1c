#!/usr/bin/env bash
# Throughput and CPU cost per request of each way to run the service (docs/scaling.md):
#
#   scripts/scaling_bench.sh MODE [REQUESTS]      # MODE: process | workers2 | ray1 | ray2
#
#   process   python -m service                        (1 process, onnxruntime 2 threads)
#   workers2  MASKGRASP_WORKERS=2 python -m service    (2 uvicorn workers x 1 thread)
#   ray1      python -m service.cluster --replicas 1 --replica-cpus 2   (1 replica, 2 threads)
#   ray2      python -m service.cluster --replicas 2   (2 replicas x 1 thread)
#
# Starts the server on a free loopback port, waits for /readyz, runs `python -m bench.load
# --url ...` (closed loop, cached prompt, 640x480 JPEG, concurrency 1,2,4,8; REQUESTS per level,
# default 40), and prints the CPU seconds the server's whole process tree (Ray's own processes
# included) spent per request during the load, less what it burns idle (measured for 10 s
# before): the figure docs/scaling.md scales from.
# Writes results/scaling/MODE/ (bench.load's load.json, load.md) and cpu.json.
set -euo pipefail
cd "$(dirname "$0")/.."
mode="${1:?mode: process | workers2 | ray1 | ray2}"
requests="${2:-40}"
PY=.venv/bin/python
port="$($PY -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
out="results/scaling/$mode"
mkdir -p "$out"
case "$mode" in
  process) cmd=($PY -m service --port "$port") ;;
  workers2) cmd=(env MASKGRASP_WORKERS=2 $PY -m service --port "$port") ;;
  ray1) cmd=($PY -m service.cluster --replicas 1 --replica-cpus 2 --port "$port") ;;
  ray2) cmd=($PY -m service.cluster --replicas 2 --port "$port") ;;
  *) echo "unknown mode $mode" >&2; exit 2 ;;
esac
"${cmd[@]}" >"$out/server.log" 2>&1 &
server=$!
trap 'kill -TERM $server 2>/dev/null; wait $server 2>/dev/null || true' EXIT
for _ in $(seq 1 240); do
  curl -sf "http://127.0.0.1:$port/readyz" >/dev/null && break
  sleep 0.5
done
curl -sf "http://127.0.0.1:$port/readyz" >/dev/null || { tail -30 "$out/server.log"; exit 1; }

# CPU seconds (user + system) of a process and all its descendants, from /proc, as JSON:
# {"total": s, "by_process": {title: s}} (Ray names its processes: ray::ProxyActor, ...).
cpu_tree() {
  $PY - "$1" <<'PY'
import json, os, sys
root = int(sys.argv[1])
children: dict[int, list[int]] = {}
ticks: dict[int, int] = {}
for entry in os.listdir("/proc"):
    if not entry.isdigit():
        continue
    try:
        fields = open(f"/proc/{entry}/stat").read().rsplit(")", 1)[1].split()
    except OSError:
        continue
    children.setdefault(int(fields[1]), []).append(int(entry))
    ticks[int(entry)] = int(fields[11]) + int(fields[12])
by_process: dict[str, float] = {}
stack = [root]
while stack:
    pid = stack.pop()
    try:
        title = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")[0].decode().strip()
    except OSError:
        title = "?"
    # Ray titles a worker by what it runs, method included ("ray::ProxyActor.receive..."): keep
    # the actor, so one process keeps one key between snapshots.
    if title.startswith("ray::"):
        title = title.split(".")[0]
    else:
        title = os.path.basename(title.split()[0]) if title else "?"
    by_process[title] = by_process.get(title, 0.0) + ticks.get(pid, 0) / os.sysconf("SC_CLK_TCK")
    stack.extend(children.get(pid, []))
print(json.dumps({"total": sum(by_process.values()), "by_process": by_process}))
PY
}

sleep 5  # let start-up work settle before counting
# What the tree burns with no request at all (Ray's GCS, raylet, controller polling...), over
# 10 s, is subtracted from the load's CPU so the per-request figure is the request's own.
idle_before="$(cpu_tree $server)"
sleep 10
before="$(cpu_tree $server)"
started="$(date +%s.%N)"
nice -n 5 $PY -m bench.load --url "http://127.0.0.1:$port" --prompts cached \
  --concurrency 1,2,4,8 --requests "$requests" --multi-prompt '' --out "$out" | tee "$out/bench.txt"
after="$(cpu_tree $server)"
ended="$(date +%s.%N)"
# bench.load sends 5 warm-up requests first; they count with the measured ones.
$PY - "$mode" "$idle_before" "$before" "$after" "$started" "$ended" "$requests" "$out" <<'PY'
import json, sys
mode, idle_before, before, after, started, ended, requests, out = sys.argv[1:]
idle_before, before, after = (json.loads(x) for x in (idle_before, before, after))
sent = 4 * int(requests) + 5  # four concurrency levels
wall = float(ended) - float(started)


def own_ms(key: str | None) -> float:
    """CPU ms per request of one process kind (or all), less its idle rate over the load."""
    def get(snapshot: dict, k: str | None) -> float:
        return snapshot["total"] if k is None else snapshot["by_process"].get(k, 0.0)
    idle_rate = (get(before, key) - get(idle_before, key)) / 10
    return 1000 * (get(after, key) - get(before, key) - idle_rate * wall) / sent


figures = {
    "mode": mode,
    "requests_sent": sent,
    "wall_s": round(wall, 1),
    "server_cpu_s": round(after["total"] - before["total"], 2),
    "idle_cpu_cores": round((before["total"] - idle_before["total"]) / 10, 3),
    "cpu_ms_per_request": round(own_ms(None), 1),
    "cpu_ms_per_request_by_process": {
        key: round(own_ms(key), 1) for key in after["by_process"] if abs(own_ms(key)) >= 0.1
    },
}
json.dump(figures, open(f"{out}/cpu.json", "w"), indent=2)
print(json.dumps(figures))
PY
