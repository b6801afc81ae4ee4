#!/usr/bin/env bash
# Try training checkpoints in the shipped library before shipping them: a scratch copy of
# policies/ with each candidate exported over the policy it would replace, then its yaw
# response on its own terrain and the track with the selector (and the generalist).
#
#   launch_scripts/try_candidates.sh [--trials N] [--speeds LIST] [--out DIR] CHECKPOINT:NAME [...]
#
# CHECKPOINT is a run's checkpoint.bin (policies/training/<run>/checkpoint.bin), NAME the
# manifest policy it replaces (flat, flat_oil, waves, stepping_stones, boxes, generalist).
# Nothing under policies/ is written. Writes DIR/manifest.toml (the scratch library),
# DIR/yaw.md (launch_scripts/yaw_response.py) and DIR/track_*.json / .csv.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
trials=25; speeds=0.5,1.0,1.5,2.0,2.5; out=""
cands=()
while [ $# -gt 0 ]; do
  case "$1" in
    --trials) trials="$2"; shift 2 ;;
    --speeds) speeds="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    -*) echo "unknown option '$1' (use --trials N, --speeds LIST, --out DIR)" >&2; exit 2 ;;
    *) cands+=("$1"); shift ;;
  esac
done
[ ${#cands[@]} -gt 0 ] || { echo "usage: $0 [--trials N] [--speeds LIST] [--out DIR] CHECKPOINT:NAME [...]" >&2; exit 2; }
out="${out:-$(mktemp -d /tmp/candidates.XXXXXX)}"
mkdir -p "$out"
cargo build --release -q -p loco-train -p loco-eval
"$root/launch_scripts/setup_venv.sh" >/dev/null
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$(ls "$root"/.venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so* | head -1)}"
cp policies/manifest.toml policies/*.onnx "$out/"
yaw_args=()
for c in "${cands[@]}"; do
  ck="${c%%:*}"; name="${c##*:}"
  [ -f "$ck" ] || { echo "no checkpoint $ck" >&2; exit 2; }
  grep -q "^name = \"$name\"" policies/manifest.toml || { echo "'$name' is not a shipped policy (policies/manifest.toml)" >&2; exit 2; }
  # The candidate serves the class of the entry it replaces, whatever it trained on.
  serves=$(awk -v n="$name" '$0 ~ "^name = \""n"\"" {f=1} f && /^terrain = / {gsub(/"/,"",$3); print $3; exit}' "$out/manifest.toml")
  target/release/loco-train export --checkpoint "$ck" --name "$name" --terrain "$serves" --policies "$out" >&2
  terrain="$serves"
  [ "$terrain" = all ] && terrain=flat
  yaw_args+=("$out/$name.onnx:$terrain")
done
launch_scripts/yaw_response.py "${yaw_args[@]}" --vx 0.5,1.0,1.5,2.0 | tee "$out/yaw.md"
for controller in selector generalist; do
  target/release/loco-eval track --controller "$controller" --manifest "$out/manifest.toml" --trials "$trials" \
    --speeds "$speeds" --threads "$(nproc)" --no-progress --out "$out"
done
echo "scratch library and results in $out" >&2
