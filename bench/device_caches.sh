#!/bin/bash
# Source in a device script (after defining `say`): the compile caches of Warp (its CUDA
# kernels: ~230 s of a fresh H100's first simulator build) and XLA (executables) in /tmp,
# so a second call on the warm machine reads them.
#   caches_in    unpacks .whlcache/caches.tar.xz and caches_xla.tar.xz (what an earlier call
#                returned) if carried
#   caches_out   returns them as $OUT/caches.tar.xz: both in one file, else Warp's there and
#                XLA's as $OUT/caches_xla.tar.xz when both are over the 16 MB a returned file
#                may be (each only if it fits)
# CACHES=0 turns both off (the caches still live in /tmp for this call).
export WARP_CACHE_PATH=${WARP_CACHE_PATH:-/tmp/warp_cache}
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/gam_jax_xla_cache}
# Only compiles of >= 5 s are kept (train steps, policy and simulator steps): the cache must
# fit the 16 MB a returned file may be (XLA_CACHE_MIN_S to change).
export JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=${XLA_CACHE_MIN_S:-5}

caches_in() {
  [ "${CACHES:-1}" = 1 ] || return 0
  local f
  # caches.tar.xz (Warp's, or both), caches_xla.tar.xz; /tmp/whlcache/ holds what an earlier
  # call on the warm machine parked there (an XLA cache does not fit one call beside the rest:
  # run(carry=[".whlxla"], command="mkdir -p /tmp/whlcache && cp .whlxla/* /tmp/whlcache/")).
  for f in .whlcache/caches*.tar.xz /tmp/whlcache/caches*.tar.xz; do
    [ -f "$f" ] || continue
    case $f in
      *caches_xla.tar.xz) [ -d "$JAX_COMPILATION_CACHE_DIR" ] && continue ;;
      *) [ -d "$WARP_CACHE_PATH" ] && continue ;;
    esac
    tar -xJf "$f" -C /tmp && say "compile caches from $f: $(du -sh /tmp/warp_cache /tmp/gam_jax_xla_cache 2>/dev/null | tr '\n\t' '  ')"
  done
}

# warp_modules: the number of modules in Warp's kernel cache (a module's folder holds its
# binaries), so a script can say how many it found carried and how many it compiled itself.
warp_modules() { find "$WARP_CACHE_PATH" -mindepth 2 -maxdepth 2 -type d 2>/dev/null | wc -l; }

# warp_new_since FILE: the module folders newer than FILE (those this call compiled).
warp_new_since() { find "$WARP_CACHE_PATH" -mindepth 2 -maxdepth 2 -type d -newer "$1" -printf '%f\n' 2>/dev/null | sort; }

caches_out() {
  [ "${CACHES:-1}" = 1 ] && [ "$WARP_CACHE_PATH" = /tmp/warp_cache ] || return 0
  _pack() {  # _pack FILE DIRS...: FILE under $OUT if it fits the 16 MB a returned file may be
    local file=$1 sz left; shift
    # Inside the call: its end (CALL_S, 600 s from the script's START) kills the call, and
    # a cache cut mid-write came back empty (2026-12-24, C1: 60 s of xz did not finish).
    left=$(( ${CALL_S:-600} - 10 - ($(date +%s) - ${START:-$(date +%s)}) ))
    if [ "$left" -lt 5 ]; then say "no time left in the call to return $file"; return 1; fi
    # shellcheck disable=SC2068  # the list splits on purpose
    if ! (cd /tmp && timeout "$left" bash -c "tar -cf - $* 2>/dev/null | xz -3 -T0" > "$OUT/$file"); then
      say "$file of $* not finished in the $left s left of the call: not returned"
      rm -f "$OUT/$file"; return 1
    fi
    sz=$(stat -c %s "$OUT/$file" 2>/dev/null || echo 0)
    if [ "$sz" -le 16000000 ]; then say "compile caches returned ($*): $file, $sz bytes (carry it back in .whlcache/)"; return 0; fi
    say "$file of $* is $sz bytes, over 16 MB: not returned"; rm -f "$OUT/$file"; return 1
  }
  # Both in one file; else Warp's (the larger saving on a fresh machine) and XLA's apart.
  _pack caches.tar.xz warp_cache gam_jax_xla_cache && return 0
  _pack caches.tar.xz warp_cache
  [ -d /tmp/gam_jax_xla_cache ] && _pack caches_xla.tar.xz gam_jax_xla_cache
  return 0
}
