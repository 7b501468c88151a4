#!/usr/bin/env bash
# Set up sortsketch on a fresh Debian machine (run as root, or with the packages
# below already installed): system packages, a virtualenv in .venv, the project.
#   scripts/setup.sh          runtime only
#   scripts/setup.sh --test   also what the test suite needs (chromium, sox, test and ROS extras)
set -euo pipefail
cd "$(dirname "$0")/.."

want_test=0
[ "${1:-}" = "--test" ] && want_test=1

packages=(espeak-ng libportaudio2 alsa-utils graphviz)
[ "$want_test" = 1 ] && packages+=(sox chromium)
python3 -m venv --help >/dev/null 2>&1 && python3 -c "import ensurepip" 2>/dev/null || packages+=(python3-venv)

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ "${#missing[@]}" -gt 0 ]; then
  if [ "$(id -u)" != 0 ]; then
    echo "setup: missing Debian packages: ${missing[*]} (run as root, or apt-get install them)" >&2
    exit 2
  fi
  echo "setup: installing ${missing[*]}" >&2
  DEBIAN_FRONTEND=noninteractive apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip 2>/dev/null || true
if [ "$want_test" = 1 ]; then
  .venv/bin/python -m pip install -q -e ".[test,ros]"
  # ROS's rosidl-parser wheel depends on the old "lark-parser" distribution, which
  # installs into the same lark/ package as lark 1.x: whichever is unpacked last
  # wins. Put lark 1.x's files back so the sketch parser always runs the lark it
  # was written for (rosidl-parser works with it).
  .venv/bin/python -m pip install -q --force-reinstall --no-deps "$(.venv/bin/python -c 'import importlib.metadata as m; print("lark==" + m.version("lark"))')"
  # lark-parser also ships "lark-stubs", type stubs of its 0.12 API. mypy reads a
  # "-stubs" package before a package's own inline types (PEP 561), so it would check
  # the sketch parser against lark 0.12 (three false errors). Only mypy reads .pyi
  # files; remove them so it checks against the lark that runs.
  rm -rf "$(.venv/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')/lark-stubs"
else
  .venv/bin/python -m pip install -q -e .
fi
