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
set -euo pipefail
root=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
troupe=target/release/troupe
[ -x "$troupe" ] || { echo "build first: cargo build --release --workspace --bins" >&2; exit 1; }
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

printf '%-10s %-8s %-12s %8s   %s\n' clip max_side detect_every frames/s "per stage: median ms per frame (busy %)"
for clip in "$root/examples/sports2d_demo.mp4" "$root/$three"; do
    name=$(basename "$clip" .mp4)
    for run in "960 1" "960 3" "4096 1" "4096 3"; do
        read -r side every <<<"$run"
        label="${name}_side${side}_every${every}"
        rm -rf "${out:?}/$label"
        "$troupe" run graph/graphs/video.toml --out "$out/$label" "${extra[@]}" \
            --set "source.paths=[\"$clip\"]" --set "preprocess.track.detect_every=$every" \
            --set "source.max_side=$side" >"$out/$label.log" 2>&1
        fps=$(grep -E '^done' "$out/$label.log" | sed -E 's/.*export [0-9]+ \(([0-9.]+)\/s\).*/\1/')
        split=$(grep -E '^\[[a-z]+\] info: [0-9]+ frames handled in' "$out/$label.log" |
            sed -E 's/^\[([a-z]+)\] info: [0-9]+ frames handled in ([0-9.]+) ms each \(median\), busy ([0-9]+) %.*/\1 \2 (\3)/' |
            paste -sd ',' | sed 's/,/, /g')
        printf '%-10s %-8s %-12s %8s   %s\n' "${name:0:10}" "$side" "$every" "$fps" "$split"
    done
done
