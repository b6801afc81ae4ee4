#!/usr/bin/env bash
# What the replay viewer needs (docs/visualization.md):
#   - viewer/node_modules: three.js, which `loco-eval view` inlines into every page at
#     build time (crates/eval/build.rs), and playwright-core, which drives Chromium in the
#     browser test; `npm ci` from viewer/package-lock.json (pinned, no download addresses);
#   - with --browser: Debian's Chromium (the browser test and `--video`) and ffmpeg
#     (`--video`), installed with apt when missing and this runs as root.
# Idempotent: does nothing that is already done.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
if ! command -v npm >/dev/null; then
  echo "setup_viewer: npm not found: install Node.js (Debian: apt-get install nodejs npm); loco-eval view needs three.js from npm" >&2
  exit 1
fi
lock=viewer/package-lock.json
stamp=viewer/node_modules/.installed-lock
if ! cmp -s "$lock" "$stamp" 2>/dev/null; then
  npm ci --prefix viewer --no-audit --no-fund --loglevel=error >&2
  cp "$lock" "$stamp"
fi
if [ "${1:-}" = "--browser" ]; then
  missing=()
  command -v chromium >/dev/null || missing+=(chromium)
  command -v ffmpeg >/dev/null || missing+=(ffmpeg)
  if [ ${#missing[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ]; then
      DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}" >&2 ||
        { apt-get update -q >&2 && DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}" >&2; }
    else
      echo "setup_viewer: ${missing[*]} missing and not root: the browser test will be skipped (apt-get install ${missing[*]})" >&2
    fi
  fi
fi
