#!/usr/bin/env bash
# HuGaDB v1 (Chereshnev & Kertész-Farkas, AIST 2017) from its public repository, github.com/romanchereshnev/HuGaDB:
# the archive of its Data folder (HumanGaitDataBase.zip, kept there in Git LFS, ~160 MB), checked against
# its LFS SHA-256; then the files the tests and the HuGaDB configs use (the `various` recordings of
# participants 01, 02, 03, 04 and 06, the corrupted-gyroscope list, the dataset's README) are copied into
# DIR and each is checked against scripts/hugadb.sha256. A file that differs is an error: nothing is
# reported on data other than these.
#
#   bash scripts/fetch-hugadb.sh DIR      (or with EXO_HUGADB=DIR set), then: export EXO_HUGADB=DIR
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
dir="${1:-${EXO_HUGADB:-}}"
if [ -z "$dir" ]; then
    echo "usage: bash scripts/fetch-hugadb.sh DIR (or set EXO_HUGADB=DIR)" >&2
    exit 2
fi
url="${HUGADB_URL:-https://media.githubusercontent.com/media/romanchereshnev/HuGaDB/master/HumanGaitDataBase.zip}"
zip_sha256=26ab06de5aed2eead220358f4d3fee5d0e7e7a79bb67e17657edf9b951daa13c # the LFS pointer's oid
sums="$here/hugadb.sha256"

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
echo "fetch-hugadb: downloading $url"
if command -v curl >/dev/null; then
    curl --fail --location --retry 3 --output "$tmp/hugadb.zip" "$url"
else
    wget --tries=3 --output-document="$tmp/hugadb.zip" "$url"
fi
echo "$zip_sha256  $tmp/hugadb.zip" | sha256sum --check --quiet - || {
    echo "fetch-hugadb: the archive's SHA-256 is not $zip_sha256 (a changed or partial download)" >&2
    exit 1
}
unzip -q "$tmp/hugadb.zip" -d "$tmp/x"

mkdir -p "$dir"
missing=0
while read -r _ name; do
    found="$(find "$tmp/x" -type f -name "$name" -print -quit)"
    if [ -z "$found" ]; then
        echo "fetch-hugadb: $name is not in the archive" >&2
        missing=1
    else
        cp "$found" "$dir/$name"
    fi
done <"$sums"
[ "$missing" = 0 ] || exit 1
(cd "$dir" && sha256sum --check --quiet "$sums") || {
    echo "fetch-hugadb: a file in $dir differs from scripts/hugadb.sha256" >&2
    exit 1
}
echo "fetch-hugadb: $(wc -l <"$sums") files in $dir match scripts/hugadb.sha256; now: export EXO_HUGADB=$dir"
