#!/usr/bin/env bash
# Make CGAL >= 6 headers available to the cgal_wrap build.
#
# Prints the CMake prefix to use (empty line = the system CGAL is new enough).
# On Debian 12 (libcgal-dev 5.5) the header-only libcgal-dev 6.0.1 package of Debian 13
# ("trixie") is downloaded with a private apt state (the system's apt configuration is not
# touched) and unpacked with dpkg-deb into third_party/cgal (ignored by git).
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
dest="$here/third_party/cgal"
want="6.0.1-1"

cgal_version_of() {  # $1: include dir -> "MAJOR.MINOR.PATCH" or nothing
  local h="$1/CGAL/version.h"
  [ -f "$h" ] || return 0
  sed -n 's/^#define CGAL_VERSION \([0-9.]*\).*/\1/p' "$h" | head -n1
}
is_ge6() { [ -n "$1" ] && [ "${1%%.*}" -ge 6 ]; }

need_root_pkgs=()
for p in libboost-dev libgmp-dev libmpfr-dev; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || need_root_pkgs+=("$p")
done
if [ ${#need_root_pkgs[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup-cgal: installing ${need_root_pkgs[*]}" >&2
    (apt-get install -y --no-install-recommends "${need_root_pkgs[@]}" >/dev/null 2>&1 ||
     { apt-get update >/dev/null && apt-get install -y --no-install-recommends "${need_root_pkgs[@]}" >/dev/null; }) >&2
  else
    echo "setup-cgal: missing ${need_root_pkgs[*]}; run: sudo apt-get install ${need_root_pkgs[*]}" >&2
    exit 1
  fi
fi

# 1. the system's (or conda/Homebrew's) CGAL, when new enough
for inc in ${CONDA_PREFIX:+$CONDA_PREFIX/include} /usr/include /usr/local/include /opt/homebrew/include; do
  v=$(cgal_version_of "$inc")
  if is_ge6 "$v"; then echo ""; exit 0; fi
done
# 2. the private copy, when already unpacked
v=$(cgal_version_of "$dest/usr/include")
if is_ge6 "$v"; then echo "$dest/usr"; exit 0; fi

# 3. fetch Debian 13's header-only package with a private apt state
command -v apt-get >/dev/null || { echo "setup-cgal: no CGAL >= 6 found and no apt-get; install CGAL >= 6 (conda-forge cgal-cpp, Homebrew cgal) and re-run" >&2; exit 1; }
src=$(ls /etc/apt/sources.list.d/debian.sources 2>/dev/null || true)
uri=""; keyring=""
if [ -n "$src" ]; then
  uri=$(sed -n 's/^URIs: *\([^ ]*\).*/\1/p' "$src" | grep -v security | head -n1)
  keyring=$(sed -n 's/^Signed-By: *\([^ ]*\).*/\1/p' "$src" | head -n1)
fi
if [ -z "$uri" ] && [ -f /etc/apt/sources.list ]; then
  uri=$(awk '$1=="deb" && $0 !~ /security/ {for(i=2;i<=NF;i++) if ($i ~ /^https?:/) {print $i; exit}}' /etc/apt/sources.list)
fi
[ -n "$uri" ] || { echo "setup-cgal: cannot find the system's Debian mirror in /etc/apt" >&2; exit 1; }
[ -n "$keyring" ] || keyring=/usr/share/keyrings/debian-archive-keyring.gpg
state=$(mktemp -d)
trap 'rm -rf "$state"' EXIT
mkdir -p "$state/lists/partial" "$state/cache/archives/partial"
echo "deb [signed-by=$keyring] $uri trixie main" > "$state/sources.list"
opts=(-o "Dir::Etc::SourceList=$state/sources.list" -o Dir::Etc::SourceParts=/dev/null
      -o "Dir::State::Lists=$state/lists" -o "Dir::Cache=$state/cache")
echo "setup-cgal: fetching libcgal-dev=$want (Debian trixie, headers only)" >&2
apt-get "${opts[@]}" update >/dev/null 2>&1 || apt-get "${opts[@]}" update >&2
(cd "$state" && apt-get "${opts[@]}" download "libcgal-dev=$want" >&2)
rm -rf "$dest" && mkdir -p "$dest"
dpkg-deb -x "$state"/libcgal-dev_*.deb "$dest"
v=$(cgal_version_of "$dest/usr/include")
is_ge6 "$v" || { echo "setup-cgal: unpacked CGAL has version '$v', expected >= 6" >&2; exit 1; }
echo "setup-cgal: CGAL $v in $dest" >&2
echo "$dest/usr"
