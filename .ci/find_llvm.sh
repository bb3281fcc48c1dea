#!/usr/bin/env bash
# Prints the path of the newest libLLVM >= 16 on this machine (empty when there is none).
best=""; bestv=0
for f in /usr/lib/x86_64-linux-gnu/libLLVM*.so* /usr/lib/aarch64-linux-gnu/libLLVM*.so* \
         /usr/lib/llvm-*/lib/libLLVM*.so*; do
  [ -e "$f" ] || continue
  v=$(basename "$f" | sed -nE 's/^libLLVM[-.]?([0-9]+).*/\1/p')
  [ -n "$v" ] || continue
  if [ "$v" -ge 16 ] && [ "$v" -gt "$bestv" ]; then best="$f"; bestv="$v"; fi
done
echo "$best"
