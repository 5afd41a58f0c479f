#!/usr/bin/env bash
# Installs what mrdome needs on Debian 12 (run as root, or with sudo):
#   mesa-vulkan-drivers  lavapipe, the CPU Vulkan driver used where there is no GPU
#   cmake nasm           build the bundled libjpeg-turbo (turbojpeg crate) with its SIMD code
#   ffmpeg               side-by-side comparisons in benchmarks; the browser tests' fake camera
#   chromium             the browser clients' tests (headless, driven by playwright-core)
#   protobuf-compiler    protoc, and libprotobuf-dev its well-known types: the agones feature's
#   libprotobuf-dev      gRPC client (the agones crate) and the tests' mock SDK server
#   nodejs npm           only where no Node is installed: the browser clients' tests
# then the browser tests' npm packages (web/package-lock.json) into web/node_modules.
# With --fuzz (and in CI, CI=true), also what deploy/fuzz.sh needs:
#   g++                  builds libFuzzer (the libfuzzer-sys crate)
#   cargo-fuzz           builds and runs the fuzz targets, from crates.io, on stable Rust
# Each step is skipped when what it installs is there already.
set -euo pipefail
fuzz=false
if [ "${1:-}" = "--fuzz" ] || [ "${CI:-}" = "true" ]; then
  fuzz=true
fi
packages=(mesa-vulkan-drivers cmake nasm ffmpeg chromium protobuf-compiler libprotobuf-dev)
command -v node >/dev/null && command -v npm >/dev/null || packages+=(nodejs npm)
$fuzz && packages+=(g++)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "system packages present: ${packages[*]}"
else
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update
  $SUDO apt-get install -y --no-install-recommends "${missing[@]}"
fi

# The browser tests' packages, exactly as locked; again only when the lock file changed.
web="$(dirname "$0")/../web"
if [ "$web/node_modules/.package-lock.json" -nt "$web/package-lock.json" ]; then
  echo "npm packages present: web/node_modules"
else
  npm ci --prefix "$web" --no-audit --no-fund
fi

cargo_fuzz_version=0.13.2
if $fuzz; then
  if cargo fuzz --version 2>/dev/null | grep -qF "$cargo_fuzz_version"; then
    echo "cargo-fuzz $cargo_fuzz_version present"
  else
    cargo install cargo-fuzz --locked --version "$cargo_fuzz_version"
  fi
fi
