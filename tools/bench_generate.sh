#!/usr/bin/env bash
# Clothed-photo benchmark (release build): the whole photo graph with and without the generate
# stage, side by side in one run, on
#   - examples/basketball1.png (640x480, two people), and
#   - a synthetic two-person close scene at 1088x1920 (`troupe synth --category close --seed 4040
#     --size 1920`, scene 1, cropped to 1088 wide; made once into target/bench-generate).
# Each graph runs RUNS times (default 5); prints the median wall time of `troupe run` and the
# median of the generate stage's own time per frame (its "frames handled" line).
#
#   tools/bench_generate.sh [RUNS]
set -euo pipefail
root=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
troupe=target/release/troupe
[ -x "$troupe" ] || { echo "build first: cargo build --release --workspace --bins" >&2; exit 1; }
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$(tools/ort-dylib-path)}"
runs=${1:-5}
out=target/bench-generate
mkdir -p "$out"
tall="$out/close_1088x1920.png"
if [ ! -f "$tall" ]; then
    ffmpeg=$(.venv/bin/python -c "import imageio_ffmpeg; print(imageio_ffmpeg.get_ffmpeg_exe())")
    rm -rf "$out/synth"
    "$troupe" synth --category close --count 2 --seed 4040 --size 1920 --out "$out/synth" >/dev/null
    "$ffmpeg" -hide_banner -loglevel error -y -i "$out/synth/close_00001/rgb.png" -vf crop=1088:1920 "$tall"
    rm -rf "$out/synth"
fi
# the photo graph without generate: export takes refine's bodies
sed -e 's/inputs.meshes = "generate.meshes"/inputs.meshes = "refine.meshes"/' \
    -e 's|\.\./\.\./examples/|'"$root"'/examples/|' graph/graphs/image.toml |
    awk 'BEGIN{RS="";ORS="\n\n"} !/id = "generate"/' > "$out/image_bodies.toml"

median() { sort -n | awk '{a[NR]=$1} END{print (NR%2 ? a[(NR+1)/2] : (a[NR/2]+a[NR/2+1])/2)}'; }
printf '%-22s %-14s %14s %24s\n' image graph "run s (median)" "generate ms/frame (median)"
for image in "$root/examples/basketball1.png" "$root/$tall"; do
    for graph in "$out/image_bodies.toml" graph/graphs/image.toml; do
        walls=() gens=()
        for _ in $(seq "$runs"); do
            start=$(date +%s.%N)
            log=$("$troupe" run "$graph" --out "$out/run" --rerun off --set "source.paths=[\"$image\"]" 2>&1)
            end=$(date +%s.%N)
            walls+=("$(echo "$end - $start" | bc)")
            g=$(sed -n 's/.*\[generate\] info: 1 frames handled in \([0-9.]*\) ms.*/\1/p' <<<"$log")
            [ -n "$g" ] && gens+=("$g")
        done
        wall=$(printf '%s\n' "${walls[@]}" | median)
        gen=-
        [ ${#gens[@]} -gt 0 ] && gen=$(printf '%s\n' "${gens[@]}" | median)
        printf '%-22s %-14s %14.2f %24s\n' "$(basename "$image")" "$(basename "$graph" .toml)" "$wall" "$gen"
    done
done
