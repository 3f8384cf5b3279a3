#!/usr/bin/env bash
# Idempotent setup: virtualenv at .venv, the package and its pinned dependencies, and a software
# Vulkan driver (Mesa lavapipe >= 24.3) where SAPIEN finds no rendering device.
# Usage: bash scripts/setup.sh   (the README's commands call it; safe to re-run)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=.venv
STAMP="$VENV/.egr_ms_installed"
TORCH=2.13.0 TORCHVISION=0.28.0  # a matched pair: torchvision 0.28 is built for torch 2.13
TORCH_CPU_INDEX=https://download.pytorch.org/whl/cpu

if [ ! -x "$VENV/bin/python" ]; then
  echo "[setup] creating virtualenv $VENV"
  "$PY" -m venv "$VENV"
fi
# Re-install only when the dependency list changed since the last successful install.
if [ ! -f "$STAMP" ] || [ pyproject.toml -nt "$STAMP" ]; then
  echo "[setup] installing packages (first run takes a few minutes)"
  pip_install() {
    # on failure print everything; on success only what is not the noise of the local index mirrors
    # and setuptools' deprecation banners
    local log
    log=$(mktemp)
    if ! "$VENV/bin/python" -m pip install -q --progress-bar off "$@" >"$log" 2>&1; then
      cat "$log" >&2
      rm -f "$log"
      return 1
    fi
    grep -v -E "is ignored: it is neither|Warning|^ +(!!|\*+|corresp|with strategy|Please|By 20|See https|name as your|Editable)|^ *$" \
      "$log" || true
    rm -f "$log"
  }
  pip_install --upgrade pip
  # torch first: mani-skill pulls torch through pytorch_kinematics, and an unpinned torch resolves to
  # a multi-GB CUDA build. The CPU wheel (2.13.0+cpu) is on PyTorch's CPU index, not on PyPI; where neither
  # that index nor a local wheel has it, PyPI's 2.13.0 (a CUDA build, which runs on the CPU too).
  if ! "$VENV/bin/python" -m pip install -q --progress-bar off --extra-index-url "$TORCH_CPU_INDEX" \
      "torch==$TORCH+cpu" >/dev/null 2>&1; then
    pip_install "torch==$TORCH"
  fi
  pip_install -e ".[dev]"
  # The [lerobot] extra (LeRobot export and its load test), with --no-deps: lerobot-dataset 0.4.4 caps
  # huggingface-hub < 0.36, opencv-python-headless < 4.13, packaging < 26 and setuptools < 81, and pip would
  # downgrade those under the simulator stack. This set, pinned, is the one the tests ran with.
  pip_install --no-deps lerobot-dataset==0.4.4 "torchvision==$TORCHVISION" datasets==4.1.1 pyarrow==26.0.1 av==15.1.0 \
    pandas==3.1.2 jsonlines==4.0.0 attrs==26.1.0 deepdiff==8.6.2 orderly-set==5.5.0 dill==0.4.0 \
    multiprocess==0.70.16 xxhash==4.1.0 termcolor==3.4.0
  # openpi's client, the reference of the websocket policy protocol that tests/test_remote.py checks egr_ms.wire
  # and egr_ms.serve against; it pins numpy < 2, but what it uses works on numpy 2 (measured), so --no-deps.
  pip_install --no-deps openpi-client==0.1.2
  touch "$STAMP"
fi

# LeRobot's dataset code imports torchvision, which must be a build of the installed torch: PyPI's torchvision is
# a CUDA build, and beside the CPU torch its compiled ops do not load and `import torchvision` fails
# ("operator torchvision::nms does not exist"). Then take the CPU build from PyTorch's CPU index; where that index
# is out of reach, keep PyPI's and install scripts/torchvision_cpu.py, which declares the two operators
# torchvision's import needs (LeRobot uses only its pure-Python transforms).
torchvision_ok() {
  "$VENV/bin/python" -c "import torchvision" >/dev/null 2>&1
}
if ! torchvision_ok; then
  if "$VENV/bin/python" -c "import torch, sys; sys.exit('+cpu' not in torch.__version__)" >/dev/null 2>&1 &&
      "$VENV/bin/python" -m pip install -q --progress-bar off --no-deps --index-url "$TORCH_CPU_INDEX" \
        "torchvision==$TORCHVISION+cpu" >/dev/null 2>&1 && torchvision_ok; then
    echo "[setup] torchvision: PyTorch's CPU build, beside the CPU torch"
  else
    SITE=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
    cp scripts/torchvision_cpu.py "$SITE/_egr_ms_torchvision_cpu.py"
    echo "import _egr_ms_torchvision_cpu" > "$SITE/_egr_ms_torchvision_cpu.pth"
    if ! torchvision_ok; then
      echo "[setup] ERROR: torchvision does not import beside this torch:" >&2
      "$VENV/bin/python" -c "import torchvision" 2>&1 | tail -n 1 >&2
      exit 1
    fi
    echo "[setup] torchvision: PyPI's CUDA build beside the CPU torch, with scripts/torchvision_cpu.py at its import"
  fi
fi

vulkan_ok() {
  "$VENV/bin/python" - <<'PYEOF' >/dev/null 2>&1
import sapien
sapien.render.RenderSystem()
PYEOF
}

if ! vulkan_ok; then
  echo "[setup] SAPIEN finds no Vulkan rendering device; installing Mesa lavapipe (software Vulkan)"
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null && grep -q bookworm /etc/os-release; then
    # Debian 12's own Mesa (22.3) is too old for SAPIEN; bookworm-backports ships 25.x.
    if ! grep -rqs bookworm-backports /etc/apt/sources.list /etc/apt/sources.list.d/; then
      printf 'Types: deb\nURIs: http://deb.debian.org/debian\nSuites: bookworm-backports\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' \
        > /etc/apt/sources.list.d/egr-ms-backports.sources
    fi
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq -t bookworm-backports \
      mesa-vulkan-drivers libvulkan1 >/dev/null
  elif [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
  fi
  if ! vulkan_ok; then
    cat >&2 <<'MSG'
[setup] ERROR: SAPIEN still finds no Vulkan rendering device.
  Install a Vulkan driver: on a machine without a GPU, Mesa's lavapipe >= 24.3
  (Debian 12: add bookworm-backports, then `apt-get install -t bookworm-backports mesa-vulkan-drivers`;
  Ubuntu >= 24.10 / Debian 13: `apt-get install mesa-vulkan-drivers`), or a GPU driver with Vulkan.
MSG
    exit 1
  fi
fi
echo "[setup] ok: $("$VENV/bin/python" -c 'import sapien, mani_skill, torch; print("sapien", sapien.__version__, "| mani_skill", mani_skill.__version__, "| torch", torch.__version__)')"
