#!/usr/bin/env bash
# Soak test: runs graph/graphs/video.toml on a clip played over and over for about MINUTES minutes
# and samples, every INTERVAL seconds, each stage process's resident memory (RSS) and the frames
# each stage has done. At the end it checks that no frame was lost (every frame the source sent
# was exported: the graph's queues are `all`), that memory grew by at most 5 % after warm-up, and
# that no shared-memory file of the run is left.
#
#   tools/soak.sh [MINUTES=30] [CLIP=examples/sports2d_demo.mp4] [INTERVAL=10]
#
# Writes OUT=target/soak/: samples.csv (time_s, process, rss_kib), run.log, and a summary on stdout.
# The exported scenes are pruned while it runs (only the newest 20 frame folders stay), and the
# per-person mesh files and overlays are not written, so that disk use stays small; the recording is
# off (Rerun's own memory is not what is soaked here).
set -euo pipefail
root=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
minutes=${1:-30}
clip=${2:-examples/sports2d_demo.mp4}
interval=${3:-10}
troupe=target/release/troupe
[ -x "$troupe" ] || { echo "build first: cargo build --release --workspace --bins" >&2; exit 1; }
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$(tools/ort-dylib-path)}"
out=target/soak
rm -rf "$out"
mkdir -p "$out"

# one pass of the clip: its frames and the seconds it takes, to size the number of passes
frames=$(.venv/bin/python - "$clip" <<'PY'
import re, subprocess, sys, imageio_ffmpeg
r = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-nostdin", "-i", sys.argv[1],
                    "-map", "0:v:0", "-f", "null", "-"], capture_output=True, text=True)
print(re.findall(r"frame=\s*(\d+)", r.stderr)[-1])
PY
)
echo "soak: $clip has $frames frames"
start=$(date +%s)
"$troupe" run graph/graphs/video.toml --out "$out/probe" --rerun off \
    --set "source.paths=[\"$root/$clip\"]" --set export.obj=false --set export.ply=false \
    --set export.overlay=false >/dev/null 2>&1
pass_s=$(( $(date +%s) - start ))
passes=$(( (minutes * 60 + pass_s - 1) / (pass_s > 0 ? pass_s : 1) ))
[ "$passes" -ge 1 ] || passes=1
rm -rf "$out/probe"
echo "soak: one pass takes ${pass_s} s; $passes passes for about $minutes minutes"
list=$(for _ in $(seq "$passes"); do printf '"%s",' "$root/$clip"; done | sed 's/,$//')

"$troupe" run graph/graphs/video.toml --out "$out/run" --rerun off --set "source.paths=[$list]" \
    --set export.obj=false --set export.ply=false --set export.overlay=false \
    >"$out/run.log" 2>&1 &
launcher=$!
echo "time_s,process,rss_kib" >"$out/samples.csv"
t0=$(date +%s)
while kill -0 "$launcher" 2>/dev/null; do
    now=$(( $(date +%s) - t0 ))
    stages=$(pgrep -P "$launcher" || true)
    for pid in $stages $(for p in $stages; do pgrep -P "$p" || true; done); do
        name=$(cat "/proc/$pid/comm" 2>/dev/null || true)
        rss=$(awk '/^VmRSS:/ {print $2}' "/proc/$pid/status" 2>/dev/null || true)
        [ -n "$name" ] && [ -n "$rss" ] && echo "$now,$name,$rss" >>"$out/samples.csv"
    done
    # keep the newest 20 frame folders
    if [ -d "$out/run/scenes" ]; then
        ls -1d "$out/run/scenes"/frame_* 2>/dev/null | head -n -20 | xargs -r rm -rf
    fi
    sleep "$interval"
done
status=0
wait "$launcher" || status=$?
end=$(( $(date +%s) - t0 ))

echo "soak: the run ended with status $status after $end s; $(grep -E '^done|^stopped' "$out/run.log" | tail -1)"
.venv/bin/python - "$out/samples.csv" "$out/run.log" "$(( frames * passes ))" <<'PY'
import collections, csv, re, sys
samples, log, expected = sys.argv[1], sys.argv[2], int(sys.argv[3])
rss = collections.defaultdict(list)
for row in csv.DictReader(open(samples)):
    rss[row["process"]].append((int(row["time_s"]), int(row["rss_kib"])))
ok = True
print(f"{'process':<18} {'after warm-up MiB':>18} {'last MiB':>9} {'growth':>7}")
for name, series in sorted(rss.items()):
    if len(series) < 4:
        continue
    # warm-up: the first tenth of the run (at least 2 samples)
    warm = series[max(2, len(series) // 10)][1]
    last = max(v for _, v in series[-3:])
    growth = (last - warm) / warm
    ok &= growth <= 0.05
    print(f"{name:<18} {warm / 1024:>18.1f} {last / 1024:>9.1f} {100 * growth:>6.1f}%")
text = open(log).read()
done = re.findall(r"^done .*", text, re.M)
counts = dict(re.findall(r"(\w+) (\d+) \(", done[-1])) if done else {}
sent, exported = int(counts.get("source", -1)), int(counts.get("export", -1))
print(f"frames: expected {expected}, source sent {sent}, exported {exported}")
ok &= sent == expected == exported
sys.exit(0 if ok else 1)
PY
verdict=$?
left=$(ls /dev/shm 2>/dev/null | grep -c '^troupe_' || true)
echo "soak: shared-memory files of troupe left in /dev/shm: $left"
[ "$status" -eq 0 ] && [ "$verdict" -eq 0 ] && [ "$left" -eq 0 ]
