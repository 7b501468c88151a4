#!/usr/bin/env bash
# Set everything up, then run the main job on its embedded default:
# the storytelling sketch repaired over simulated interactions (no robot needed).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
exec .venv/bin/sortsketch session storytelling "$@"
