#!/usr/bin/env bash
# System packages RoboCloud's tests and demo need on a fresh Debian machine (run as root).
#   libusb-1.0-0          Open3D will not import without it
#   iproute2              `ip netns` for the multicast test inside a private network namespace;
#                         `tc` (tbf rate caps) for the fault lab (tests/netlab.py)
#   nftables              the fault lab's packet loss and partitions (this kernel has no netem; no
#                         iptables installed: nft's netdev ingress `numgen random` drops per packet)
#   default-jdk-headless  LCM's TCP hub (lcm.lcm.TCPService) and the lcm-spy types jar
#   xvfb                  lcm-spy needs a display
#   chromium              the web page's headless-browser test
#   libglib2.0-0          lcm's wheel links the system GLib (the robot needs it too)
#   opencv-data           OpenCV's trained Haar face cascades (the face blur before a crop goes
#                         to a public service; OpenCV 5's wheel no longer ships them)
#   wireguard-go, wireguard-tools  the WireGuard recipe test (userspace WireGuard; docs/security.md)
# With --bench also what only the benches use:
#   opencv-doc            real stereo depth (Middlebury "Aloe" sample data) for bench/codec.py
set -euo pipefail
pkgs=(libglib2.0-0 libusb-1.0-0 iproute2 nftables default-jdk-headless xvfb chromium chromium-driver opencv-data
  wireguard-go wireguard-tools)
if [ "${1:-}" = "--bench" ]; then pkgs+=(opencv-doc); fi
missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "system packages: all present"
  exit 0
fi
if [ "$(id -u)" -ne 0 ]; then
  echo "missing system packages (${missing[*]}); run this script as root" >&2
  exit 1
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${missing[@]}"
