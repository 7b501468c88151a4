#!/usr/bin/env bash
# mypy on the package as it is installed: setuptools maps drivers/ and web/ into
# sortsketch (package-dir), which mypy cannot follow, so check a tree of links laid out
# the installed way; `from sortsketch.drivers...` is then checked instead of being Any.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
tree=$(mktemp -d)
trap 'rm -rf "$tree"' EXIT
mkdir "$tree/sortsketch"
for entry in sortsketch/*; do ln -s "$root/$entry" "$tree/sortsketch/"; done
ln -s "$root/drivers" "$tree/sortsketch/drivers"
cd "$tree"
exec "$root/.venv/bin/mypy" --config-file "$root/pyproject.toml" -p sortsketch
