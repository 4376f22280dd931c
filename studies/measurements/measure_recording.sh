#!/bin/bash
# File size and wall time of `cnmp record obstacle2d --n-demos N --n-valid 0` in a fresh process, for
# each N: studies/measurements/measure_recording.sh REPO N... (REPO: a checkout to measure, e.g. an older commit)
cd $1; shift
for n in "$@"; do
  rm -f /tmp/rec_$n.h5*
  s=$(date +%s.%N); ${PYTHON:-python} -c "
from cnmp_cli import record
record('obstacle2d', '/tmp/rec_$n.h5', n_demos=$n, n_valid=0)" >/dev/null 2>&1; e=$(date +%s.%N)
  echo "$(basename $PWD) n=$n size_MB=$(du -m /tmp/rec_$n.h5 | cut -f1) seconds=$(echo "$e - $s" | bc)"
  rm -f /tmp/rec_$n.h5
done
