# Shared by the LeRobot scripts: pick where the pinned torch builds come from.
# Usage: source scripts/_torch_index.sh; torch_from_index "torch==X torchvision==Y" "about N GB"
# Sets NUDGE_TORCH for scripts/_env.sh: CPU builds from NUDGE_TORCH_INDEX (default
# https://download.pytorch.org/whl/cpu) where that index is reachable, otherwise PyPI's
# (CUDA builds of the size given).
torch_from_index() {
  local pins="$1" size="$2"
  local index="${NUDGE_TORCH_INDEX:-https://download.pytorch.org/whl/cpu}"
  if python3 -c "import sys, urllib.request; urllib.request.urlopen(sys.argv[1] + '/torch/', timeout=10)" \
      "$index" >/dev/null 2>&1; then
    export NUDGE_TORCH="$pins --index-url $index"
  else
    echo "$index is unreachable: installing $pins from PyPI (CUDA builds, $size)"
    export NUDGE_TORCH="$pins"
  fi
}
