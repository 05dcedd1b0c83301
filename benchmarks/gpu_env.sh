# Sourced by the device stage scripts (gpu_design.sh, gpu_issue5.sh): the repo on PYTHONPATH,
# unbuffered output, and where results go. $1: the default results root (ROOT overrides it);
# OUT: where the tarball for this machine goes; LIMIT: seconds per command (the device's 10-minute
# calls less the install and the tarball).
set -u
export PYTHONPATH="$PWD:${PYTHONPATH:-}" PYTHONUNBUFFERED=1
root=${ROOT:-$1}
out=${OUT:-/tmp}
limit=${LIMIT:-540}
mkdir -p "$root"
