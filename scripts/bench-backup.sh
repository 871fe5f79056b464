#!/bin/bash
# Backup size against store size (BENCHMARKS.md, "Backup and restore"): serve a store
# bootstrapped from $1 in $2 on port $3, GET /v1/backup, du, verify-backup, restore, serve the
# restored store and list it.
set -e
DATA=$1; WORK=$2; PORT=$3
BIN=$(cd "$(dirname "$0")/.." && pwd)/target/release/mocapdb
rm -rf $WORK; mkdir -p $WORK
MOCAPDB__STORE__PATH=$WORK/store MOCAPDB__MODEL__PATH=$WORK/model.bin \
MOCAPDB__MODEL__BOOTSTRAP_FROM=$DATA MOCAPDB__SERVER__BIND=127.0.0.1:$PORT \
  $BIN serve > $WORK/serve.log 2>&1 &
PID=$!
for i in $(seq 1 600); do curl -sf http://127.0.0.1:$PORT/readyz >/dev/null && break; sleep 1; done
T0=$(date +%s.%N)
curl -sf http://127.0.0.1:$PORT/v1/backup -o $WORK/backup.tar
T1=$(date +%s.%N)
kill $PID; wait $PID || true
echo "store du: $(du -sb $WORK/store | cut -f1) bytes ($(du -sh $WORK/store | cut -f1))"
echo "archive: $(stat -c %s $WORK/backup.tar) bytes; backup took $(echo "$T1 - $T0" | bc) s"
$BIN verify-backup $WORK/backup.tar
rm -rf $WORK/restored $WORK/restored.bodies
/usr/bin/time -f "restore: %e s, max RSS %M KB" $BIN restore $WORK/backup.tar --store $WORK/restored --model $WORK/restored-model.bin
echo "restored du: $(du -sb $WORK/restored | cut -f1) bytes"
tar -tvf $WORK/backup.tar | head -3; echo "entries: $(tar -tf $WORK/backup.tar | wc -l)"
MOCAPDB__STORE__PATH=$WORK/restored MOCAPDB__MODEL__PATH=$WORK/restored-model.bin \
MOCAPDB__MODEL__BOOTSTRAP_FROM=$DATA MOCAPDB__SERVER__BIND=127.0.0.1:$PORT \
  $BIN serve > $WORK/serve2.log 2>&1 &
PID=$!
for i in $(seq 1 600); do curl -sf http://127.0.0.1:$PORT/readyz >/dev/null && break; sleep 1; done
echo "restored service: $(curl -sf "http://127.0.0.1:$PORT/v1/takes?limit=1000" | python3 -c 'import json,sys; print(len(json.load(sys.stdin)["takes"]), "takes")')"
curl -sf http://127.0.0.1:$PORT/v1/model | python3 -c 'import json,sys; m=json.load(sys.stdin); print("model", m["generation"], m["fingerprint"])'
kill $PID; wait $PID || true
