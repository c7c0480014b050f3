#!/usr/bin/env bash
# Scale measurement of rhp-ingest + rhp-features (release) on generated highD recordings.
set -euo pipefail
B=$(realpath "${B:-target/release}")   # the release binaries
S=${S:-scale-run}; mkdir -p "$S"; S=$(realpath "$S")   # generated data and stores (large)
R=${R:-3}
cd $S
T() { local name=$1; shift; /usr/bin/time -v "$@" > $S/$name.out 2> $S/$name.err; \
  echo "$name: $(grep -E 'Elapsed' $S/$name.err | awk '{print $NF}'), max RSS $(grep 'Maximum resident' $S/$name.err | awk '{print $NF}') KB"; }
if [ ! -f raw/.done-$R ]; then rm -rf raw; T synth $B/rhp-ingest synth highd --out raw --recordings $R --minutes 15 --seed 7; touch raw/.done-$R; fi
if [ ! -f rawshort/.done ]; then rm -rf rawshort; T synthshort $B/rhp-ingest synth highd --out rawshort --recordings 1 --minutes 3 --seed 11; touch rawshort/.done; fi
du -sh raw rawshort
rm -rf s5 s25 sshort
T ingest5 $B/rhp-ingest highd --raw raw --store s5 --json
T features5 $B/rhp-features --store s5 --json
T ingest25 $B/rhp-ingest highd --raw raw --store s25 --hz 25 --json
T features25keys $B/rhp-features --store s25 --preset paper --layout keys --json
T ingestshort $B/rhp-ingest highd --raw rawshort --store sshort --hz 25 --json
T features25dense $B/rhp-features --store sshort --preset paper --json
cp -r sshort/windows sshort/windows-dense
T features25denseN8 $B/rhp-features --store sshort --anchors every-frame --json
for s in s5 s25 sshort; do for d in tracks risk windows; do echo "$s/$d: $(du -sb $s/$d | cut -f1) bytes"; done; done
echo "sshort/windows-dense (N=30): $(du -sb sshort/windows-dense | cut -f1) bytes"
for f in features5 features25keys features25dense features25denseN8; do echo "$f:"; grep -E 'units|rows|s$' $S/$f.err | grep -vE '^\s' | head -4; done
