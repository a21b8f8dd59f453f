#!/usr/bin/env bash
# Video throughput benchmark (release build, body level): graph/graphs/video.toml end to end on
#   - examples/sports2d_demo.mp4 (1768x994, 230 frames, mostly one person), and
#   - a synthetic three-person clip at 1080x1920 (portrait; `troupe synth --video --seed 4040
#     --size 1920`, its sequence 1 cropped to 1080 wide and encoded to H.264; made once),
# each with MoveNet on every frame and with `tracking.detect_every = 3`, at the graph's `max_side`
# (960) and at the clip's own resolution, side by side in one run.
# Prints per run the frames per second and, per stage, the median time it took per frame and how
# busy it was (the stages run in parallel processes: the slowest bounds the throughput).
#
#   tools/bench_video.sh [EXTRA troupe run ARGS...]     e.g. --rerun save to include the recording
#
# Environment: TROUPE_BINS=DIR1:DIR2 runs every case with the `troupe` (and stage binaries) of each
# folder in turn, back to back (e.g. a baseline built from an earlier commit into another target
# folder, then today's: target/base:target/release); BENCH_CLIPS=sports2d runs the Sports2D clip
# only; BENCH_CASES="960 1" runs only those max_side/detect_every cases (pairs, ';'-separated).
set -euo pipefail
root=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
IFS=: read -r -a bins <<<"${TROUPE_BINS:-target/release}"
for b in "${bins[@]}"; do
    [ -x "$b/troupe" ] || { echo "build first: cargo build --release --workspace --bins ($b/troupe)" >&2; exit 1; }
done
troupe=${bins[0]}/troupe
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$(tools/ort-dylib-path)}"
ffmpeg=$(.venv/bin/python -c "import imageio_ffmpeg; print(imageio_ffmpeg.get_ffmpeg_exe())")
out=target/bench-video
mkdir -p "$out"
three="$out/three_1080x1920.mp4"
if [ ! -f "$three" ]; then
    rm -rf "$out/synth"
    "$troupe" synth --video --count 2 --seed 4040 --size 1920 --frames 90 --out "$out/synth" >/dev/null
    "$ffmpeg" -hide_banner -loglevel error -y -framerate 30 -i "$out/synth/video_00001/frame_%05d/rgb.png" \
        -vf crop=1080:1920 -c:v libx264 -crf 18 -pix_fmt yuv420p "$three"
    rm -rf "$out/synth"
fi
extra=("$@")
[[ " ${extra[*]} " == *" --rerun "* ]] || extra+=(--rerun off)

clips=("$root/examples/sports2d_demo.mp4" "$root/$three")
[ "${BENCH_CLIPS:-}" = sports2d ] && clips=("$root/examples/sports2d_demo.mp4")
IFS=';' read -r -a cases <<<"${BENCH_CASES:-960 1;960 3;4096 1;4096 3}"
printf '%-16s %-10s %-8s %-12s %8s   %s\n' binaries clip max_side detect_every frames/s "per stage: median ms per frame (busy %)"
for clip in "${clips[@]}"; do
    name=$(basename "$clip" .mp4)
    for run in "${cases[@]}"; do
      for bin in "${bins[@]}"; do
        read -r side every <<<"$run"
        label="${name}_side${side}_every${every}_$(basename "$bin")"
        rm -rf "${out:?}/$label"
        "$bin/troupe" run graph/graphs/video.toml --out "$out/$label" "${extra[@]}" \
            --set "source.paths=[\"$clip\"]" --set "preprocess.track.detect_every=$every" \
            --set "source.max_side=$side" >"$out/$label.log" 2>&1
        fps=$(grep -E '^done' "$out/$label.log" | sed -E 's/.*export [0-9]+ \(([0-9.]+)\/s\).*/\1/')
        split=$(grep -E '^\[[a-z]+\] info: [0-9]+ frames handled in' "$out/$label.log" |
            sed -E 's/^\[([a-z]+)\] info: [0-9]+ frames handled in ([0-9.]+) ms each \(median\), busy ([0-9]+) %.*/\1 \2 (\3)/' |
            paste -sd ',' | sed 's/,/, /g')
        # preprocess's fitting time per frame (its per-frame log lines), median
        fitting=$(grep -E '^\[preprocess\] info: frame [0-9]+: ' "$out/$label.log" |
            sed -nE 's/.*fitting ([0-9.]+),.*/\1/p' | sort -n | awk '{v[NR]=$1} END {if (NR) print v[int((NR+1)/2)]; else print "-"}')
        printf '%-16s %-10s %-8s %-12s %8s   %s; fitting %s ms\n' "$(basename "$bin")" "${name:0:10}" "$side" "$every" "$fps" "$split" "$fitting"
      done
    done
done
