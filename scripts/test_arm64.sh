#!/usr/bin/env bash
# `make test-arm64`: the robot's install and tests on linux/arm64, emulated (run as root).
#
#   1. Debian packages debootstrap, qemu-user-static, binfmt-support (installed if missing);
#      binfmt_misc mounted and qemu-aarch64 registered with update-binfmts (no systemd needed).
#   2. A Debian bookworm arm64 root made by debootstrap (minbase + $ROOT_PKGS below), cached
#      outside the repository in $ROBOCLOUD_ARM64_CACHE
#      (default /var/cache/robocloud/arm64-bookworm); the mirror is the host's own apt source.
#   3. Inside it: a venv with '.[agent]' from wheels only (--only-binary=:all:) plus the test
#      tools (pytest, pytest-timeout, hypothesis); pip's cache stays in the root.
#   4. A subset of the tests marked agent_only (ARM64_TESTS below), then one recorded frame through
#      the agent's perception + codec (tests/agent/frame_digest.py --check) on arm64 and on this
#      machine, each against x86_64's committed output.
# CI runs it after `make test` (.ci/run). Cold (no cached root) it debootstraps first; warm it
# reuses the root and the venv and only reinstalls the project. A Debian mirror or PyPI that
# cannot be reached fails the run with a message saying so (never a silent skip).
set -euo pipefail

HERE="${ROBOCLOUD_SRC:-$(cd "$(dirname "$0")/.." && pwd)}"  # the tree to test
CACHE="${ROBOCLOUD_ARM64_CACHE:-/var/cache/robocloud}"
RFS="$CACHE/arm64-bookworm"
HOST_PY="${HOST_PY:-$HERE/.venv/bin/python}"  # x86_64 side of the digest
# The agent_only tests run under emulation, ~30x slower than native: the whole agent_only set
# (~300 tests, ~4 min native on this 2-core machine under load) would take well over an hour,
# so a subset runs (132 tests, ~19 s native under load, ~5-10 min here). Chosen for what can
# differ on another CPU architecture or libc build: the codec (numpy integer/float kernels,
# rANS, the organized mode), perception's numerics, the wire (lcm-gen bindings and message byte
# layouts), OpenCV's JPEG/PNG, the OI byte protocol and its parser over a real pty, odometry,
# camera replay, config and viewpoints. Left out: the multi-process mission/link/end-to-end/
# spy tests (processes, hubs and timeouts, no architecture-specific code; a Java hub and
# network namespaces for tcpq/udpm), and within the chosen files every test slower than ~1 s
# native (fuzzers, hypothesis sweeps, import-graph subprocesses) — ARM64_DESELECT below.
# The recorded-frame check after the tests covers perception + codec end to end.
ARM64_TESTS="${ARM64_TESTS:-tests/lcmtypes/test_codec.py tests/lcmtypes/test_codec_organized.py
  tests/lcmtypes/test_bindings.py tests/lcmtypes/test_messages.py tests/lcmtypes/test_images.py
  tests/agent/test_perception.py tests/agent/test_scan.py tests/agent/test_config.py
  tests/agent/test_viewpoints.py tests/firmware_bridge/test_oi_parser.py
  tests/firmware_bridge/test_oi_protocol.py tests/firmware_bridge/test_oi_odometry.py
  tests/firmware_bridge/test_camera_replay.py}"
ARM64_DESELECT="${ARM64_DESELECT:-fuzz or random or png_bomb or nothing_heavy or any_box_on_the_floor
  or box_ahead_gives_ranges or stale_binding or extreme_coordinates or depth_discontinuity
  or depth_png_conversion or encoders_wrap_both_ways or floating_part_joins or frame_round_trip
  or garbage_lists or inter_channel_prediction or lattice_depth_round_trip or loop_and_defaults
  or nonfinite_depth or object_fields_are_consistent or synthetic_depth_frame
  or small_table_side or wrap_delta_recovers}"
# Debian packages of the robot: lcm's wheel links the system's GLib (libglib-2.0.so.0), on x86_64
# and aarch64 alike; a minimal Debian lacks it (Raspberry Pi OS ships it)
ROOT_PKGS="python3 python3-venv ca-certificates libglib2.0-0"
t_start=$(date +%s)

say() { printf 'test-arm64: %s\n' "$*" >&2; }

if [ "$(id -u)" -ne 0 ]; then
  say "must run as root (debootstrap, binfmt_misc, chroot)"
  exit 1
fi

# --- 1. emulation --------------------------------------------------------------------------------
need=()
for p in debootstrap qemu-user-static binfmt-support; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || need+=("$p")
done
if [ ${#need[@]} -gt 0 ]; then
  say "installing ${need[*]}"
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" \
    || { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
           --no-install-recommends "${need[@]}"; } \
    || { say "FAILED: could not install ${need[*]} (Debian mirror unreachable?)"; exit 1; }
fi
mountpoint -q /proc/sys/fs/binfmt_misc || mount -t binfmt_misc binfmt_misc /proc/sys/fs/binfmt_misc
update-binfmts --enable qemu-aarch64 >/dev/null 2>&1 || true
if ! grep -q '^enabled' /proc/sys/fs/binfmt_misc/qemu-aarch64 2>/dev/null; then
  say "qemu-aarch64 is not registered in binfmt_misc (update-binfmts --display qemu-aarch64)"
  exit 1
fi

# --- 2. the arm64 root ---------------------------------------------------------------------------
if [ ! -e "$RFS/.robocloud-root-complete" ]; then
  mirror="${ROBOCLOUD_DEBIAN_MIRROR:-}"
  [ -n "$mirror" ] || mirror="$(awk '/^URIs:/{print $2; exit}' /etc/apt/sources.list.d/*.sources 2>/dev/null || true)"
  [ -n "$mirror" ] || mirror="$(awk '/^deb /{print $2; exit}' /etc/apt/sources.list 2>/dev/null || true)"
  [ -n "$mirror" ] || mirror="http://deb.debian.org/debian"
  say "debootstrap bookworm arm64 into $RFS (mirror: $mirror)"
  rm -rf "$RFS.partial"
  mkdir -p "$CACHE"
  if ! debootstrap --arch=arm64 --variant=minbase --include="$(tr ' ' , <<<"$ROOT_PKGS")" \
    bookworm "$RFS.partial" "$mirror" >"$CACHE/debootstrap.log" 2>&1; then
    tail -n 5 "$CACHE/debootstrap.log" >&2 || true
    say "FAILED: debootstrap could not build the bookworm arm64 root from $mirror (mirror" \
      "unreachable or incomplete? set ROBOCLOUD_DEBIAN_MIRROR; log: $CACHE/debootstrap.log)"
    rm -rf "$RFS.partial"
    exit 1
  fi
  rm -rf "$RFS"
  mv "$RFS.partial" "$RFS"
  touch "$RFS/.robocloud-root-complete"
fi
t_root=$(date +%s)

mounted=()
cleanup() {
  for ((i = ${#mounted[@]} - 1; i >= 0; i--)); do umount -l "${mounted[$i]}" 2>/dev/null || true; done
}
trap cleanup EXIT
for m in proc sys dev dev/pts; do
  mkdir -p "$RFS/$m"
  if ! mountpoint -q "$RFS/$m"; then
    case "$m" in
      proc) mount -t proc proc "$RFS/proc" ;;
      *) mount --bind "/$m" "$RFS/$m" ;;
    esac
  fi
  mounted+=("$RFS/$m")
done
cp /etc/resolv.conf "$RFS/etc/resolv.conf"
# the host's CA bundle (it may hold a proxy's CA the root's ca-certificates lacks)
cp /etc/ssl/certs/ca-certificates.crt "$RFS/etc/ssl/certs/host-ca.crt"

in_root() {
  chroot "$RFS" /usr/bin/env -i HOME=/root PATH=/opt/venv/bin:/usr/bin:/bin LANG=C.UTF-8 \
    PIP_CERT=/etc/ssl/certs/host-ca.crt SSL_CERT_FILE=/etc/ssl/certs/host-ca.crt \
    PIP_CACHE_DIR=/var/cache/pip PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONDONTWRITEBYTECODE=1 "$@"
}
say "root: $(in_root uname -m), $(in_root python3 --version)"
missing_pkgs=()
for p in $ROOT_PKGS; do
  in_root dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" \
    || missing_pkgs+=("$p")
done
if [ ${#missing_pkgs[@]} -gt 0 ]; then  # a root cached before the list grew
  say "installing ${missing_pkgs[*]} in the root"
  in_root apt-get update -qq
  in_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    "${missing_pkgs[@]}" >/dev/null
fi

# --- 3. the robot's install ----------------------------------------------------------------------
# the project as a wheel (pure Python, built here), its dependencies from wheels only inside
rm -rf "$RFS/work"
mkdir -p "$RFS/work/robocloud" "$RFS/work/dist"
# (deploy/: the example configs and units tests read; scripts/: the bindings' freshness check)
for p in pyproject.toml README.md agent firmware_bridge lcmtypes edge_server tests deploy scripts; do
  cp -r "$HERE/$p" "$RFS/work/robocloud/"
done
find "$RFS/work/robocloud" -name __pycache__ -prune -exec rm -rf {} +
"$HOST_PY" -m pip wheel -q --no-deps -w "$RFS/work/dist" "$RFS/work/robocloud" >/dev/null 2>&1 \
  || { say "building the project wheel failed"; exit 1; }
rm -rf "$RFS/work/robocloud/build" "$RFS/work/robocloud"/*.egg-info
whl="/work/dist/$(basename "$(ls "$RFS"/work/dist/robocloud-*.whl)")"
[ -x "$RFS/opt/venv/bin/python" ] || in_root python3 -m venv /opt/venv
# pip's resolver runs under qemu too (minutes on a loaded machine): the dependencies are
# installed again only when pyproject.toml changed since the root's venv last installed them
# (a cold root always installs; `make test` resolves the aarch64 wheels on every run)
deps_key="$(sha256sum "$HERE/pyproject.toml" | cut -c1-16)"
marker="$RFS/opt/venv/.robocloud-deps-$deps_key"
if [ -e "$marker" ]; then
  say "'.[agent]' dependencies as installed for pyproject.toml $deps_key: only the project is reinstalled"
else
  if ! in_root python -m pip install -q --only-binary=:all: pytest pytest-timeout hypothesis; then
    say "FAILED: pip in the arm64 root could not install the test tools (PyPI unreachable?)"
    exit 1
  fi
  if ! in_root python -m pip install -q --only-binary=:all: "$whl[agent]"; then
    say "'.[agent]' does not install from wheels on arm64 (see scripts/check_arm_wheels.py)"
    exit 1
  fi
  rm -f "$RFS"/opt/venv/.robocloud-deps-*
  touch "$marker"
fi
in_root python -m pip install -q --no-deps --force-reinstall "$whl"  # this tree's code
for m in open3d onnxruntime sklearn; do
  if in_root python -c "import $m" 2>/dev/null; then say "$m is importable in the robot venv"; exit 1; fi
done
t_install=$(date +%s)

# --- 4. tests and the recorded frame -------------------------------------------------------------
# pytest reads its arguments from a file (one a line: the -k expression has spaces)
# shellcheck disable=SC2086
printf '%s\n' -q -m agent_only -p no:cacheprovider -k "not ($(tr -s ' \n' ' ' <<<"$ARM64_DESELECT"))" \
  $ARM64_TESTS >"$RFS/work/pytest_args.txt"
say "pytest: $(wc -w <<<"$ARM64_TESTS") files of the agent_only set (under qemu: slow)"
in_root sh -c "cd /work/robocloud && python -m pytest @/work/pytest_args.txt"
t_tests=$(date +%s)
# the recorded frame against x86_64's committed output (tests/agent/data/recorded_frame_x86_64.json):
# >= 99.9 % of the points in the same objects, byte-identical codec payloads on the committed masks
x86_rc=0
x86="$(cd / && PYTHONPATH="$HERE" "$HOST_PY" "$HERE/tests/agent/frame_digest.py" --check)" || x86_rc=$?
arm_rc=0
arm="$(in_root sh -c 'cd / && python /work/robocloud/tests/agent/frame_digest.py --check \
  /work/robocloud/tests/agent/data/recorded_frame_x86_64.json')" || arm_rc=$?
say "arm64:  $arm"
say "x86_64: $x86"
t_end=$(date +%s)
say "times: root $((t_root - t_start)) s, install $((t_install - t_root)) s, tests $((t_tests - t_install)) s, frame $((t_end - t_tests)) s, total $((t_end - t_start)) s"
if [ "$x86_rc" -ne 0 ]; then
  say "FAILED: this x86_64 tree no longer matches its committed frame output (rewrite it with" \
    "tests/agent/frame_digest.py --write after a deliberate perception/codec change)"
  exit 1
fi
if [ "$arm_rc" -ne 0 ]; then
  say "FAILED: the arm64 root differs from x86_64's committed frame output (see the arm64 line)"
  exit 1
fi
say "passed: on arm64 the recorded frame keeps the objects' points and the codec's bytes of x86_64"
