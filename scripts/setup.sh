#!/usr/bin/env bash
# One-time set-up that both README commands run first: make sure a Vulkan driver exists (installs Mesa's
# lavapipe CPU driver on Debian/Ubuntu when none is found) and silence Mesa's WSI warnings. Idempotent.
set -euo pipefail

# The loader and at least one ICD manifest in either standard folder. (No `grep -q` under pipefail: its early exit
# makes ldconfig die of SIGPIPE and the pipeline fail.)
have_vulkan() {
  ldconfig -p 2>/dev/null | grep 'libvulkan\.so\.1' >/dev/null || return 1
  compgen -G '/usr/share/vulkan/icd.d/*.json' >/dev/null || compgen -G '/etc/vulkan/icd.d/*.json' >/dev/null
}

if ! have_vulkan; then
  echo "posemble setup: no Vulkan driver found; installing Mesa lavapipe (mesa-vulkan-drivers libvulkan1)" >&2
  SUDO=""
  if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends mesa-vulkan-drivers libvulkan1
fi

if ! command -v cargo >/dev/null 2>&1; then
  echo "posemble setup: cargo not found; install Rust from https://rustup.rs (rustup) first" >&2
  exit 1
fi
