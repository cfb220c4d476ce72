#!/bin/bash
# Issue 11's GPU checks in one short device session: the CUDA tests (tests/test_devices.py) and
# benchmarks/gpu_transfer.py at the paper's sizes, on CUDA and, for the side-by-side baseline, on the
# same machine's CPUs. The device machine has torch with CUDA, h5py, matplotlib, rich, typer and
# scikit-image but not the simulators or the store's packages, and no network, so:
#
#   here, once:      bash scripts/device_check.sh --prepare
#                    (Python 3.12 wheels into .device-wheels/, dm-control without the locomotion and
#                    dog assets tarp never loads, 27 MB; the GL loaders' .debs into .gl/)
#   on the device:   bash scripts/device_check.sh         (carry .device-wheels and .gl)
#
# Results go to $OUT (gpu.txt, tests.txt, gpu_transfer.json); about 6 minutes after the machine starts.
set -u
WHEELS=.device-wheels
PINS="mujoco==3.3.0 dm-control==1.0.28 dm-env==2.0 dm-tree==0.1.10 labmaze==1.0.6 glfw==2.11.1 pyopengl==4.0.0
      gymnasium==1.4.0 farama-notifications==0.0.6 sqlalchemy==2.1.10 alembic==1.20.1 mako==1.4.3 greenlet"

if [ "${1:-}" = "--prepare" ]; then
  set -e
  mkdir -p "$WHEELS" .gl /tmp/amd64/partial
  pip download -q -d "$WHEELS" --only-binary=:all: --python-version 3.12 --platform manylinux2014_x86_64 \
    --platform manylinux_2_17_x86_64 --platform manylinux_2_28_x86_64 --no-deps $PINS
  python3 - "$WHEELS"/dm_control-*.whl <<'EOF'
import os, sys, zipfile
src = sys.argv[1]
drop = ("dm_control/locomotion/", "dm_control/suite/dog_assets/", "dm_control/blender/")
with zipfile.ZipFile(src) as zin, zipfile.ZipFile(src + ".tmp", "w", zipfile.ZIP_DEFLATED) as zout:
    for item in zin.infolist():
        if not item.filename.startswith(drop):
            data = zin.read(item.filename)
            if item.filename.endswith(".dist-info/RECORD"):
                data = "".join(l for l in data.decode().splitlines(True) if not l.startswith(drop)).encode()
            zout.writestr(item, data)
os.replace(src + ".tmp", src)
EOF
  o='-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=/tmp/amd64'
  apt-get $o update -qq
  (cd .gl && apt-get $o download libvulkan1 libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2)
  du -sh "$WHEELS" .gl
  exit 0
fi

OUT=${OUT:-/tmp/device-out}
mkdir -p "$OUT"
for f in .gl/*.deb; do dpkg -x "$f" /; done
ldconfig
NV=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
[ -f "$NV" ] && export __EGL_VENDOR_LIBRARY_FILENAMES=$NV
python3 -m pip install -q --no-index --no-deps "$WHEELS"/*.whl 2>&1 | tail -3
export MUJOCO_GL=egl PYTHONPATH=$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"
python3 -c "import torch, mujoco; print('torch', torch.__version__, 'cuda', torch.version.cuda, 'mujoco', mujoco.__version__)" \
  | tee -a "$OUT/gpu.txt"
timeout 150 python3 -m pytest -q -p no:cacheprovider -rs tests/test_devices.py 2>&1 | tail -15 | tee "$OUT/tests.txt"
timeout 200 python3 benchmarks/gpu_transfer.py --device cuda 2>&1 | tail -2 | tee -a "$OUT/gpu_transfer.json"
# The baseline on the same machine's 16 CPU cores: half the steps (the same warm-up share), as it is slower.
timeout 240 python3 benchmarks/gpu_transfer.py --device cpu --steps 2000 --initial 500 2>&1 | tail -2 \
  | tee -a "$OUT/gpu_transfer.json"
