#!/usr/bin/env bash
# Every suite with oracle-flow and random, oracle-replay on three; JSON, tables and wall times
# into out/eval/results/ (the README's Evaluation table). Run from the repository root.
mkdir -p out/eval/results
# Build first: cargo build --release -p clothcorr
B="${B:-target/release/clothcorr}"
R=out/eval/results
for s in fold-aligned fold-easy fold-medium fold-hard fold-multistep smooth-crumpled smooth-flipped smooth-align; do
  /usr/bin/time -f "$s suite-load %e s" $B suite show $s > $R/show_$s.txt 2>> $R/times.txt
  for p in oracle-flow random; do
    /usr/bin/time -f "$s $p %e s" $B eval --policy $p --suite $s --json $R/${s}_${p}.json > $R/${s}_${p}.txt 2>> $R/times.txt
  done
done
for s in fold-aligned fold-easy fold-multistep; do
  /usr/bin/time -f "$s oracle-replay %e s" $B eval --policy oracle-replay --suite $s --json $R/${s}_oracle-replay.json > $R/${s}_oracle-replay.txt 2>> $R/times.txt
done
echo done >> $R/times.txt
