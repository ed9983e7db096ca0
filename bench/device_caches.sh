#!/bin/bash
# Source in a device script (after defining `say`): the compile caches of Warp (its CUDA
# kernels: ~230 s of a fresh H100's first simulator build) and XLA (executables) in /tmp,
# so a second call on the warm machine reads them.
#   caches_in    unpacks .whlcache/caches.tar.xz (what an earlier call returned) if carried
#   caches_out   returns them as $OUT/caches.tar.xz: both, else Warp's alone when both are
#                over the 16 MB a returned file may be (the larger saving), else nothing
# CACHES=0 turns both off (the caches still live in /tmp for this call).
export WARP_CACHE_PATH=${WARP_CACHE_PATH:-/tmp/warp_cache}
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/gam_jax_xla_cache}
# Only compiles of >= 5 s are kept (train steps, policy and simulator steps): the cache must
# fit the 16 MB a returned file may be (XLA_CACHE_MIN_S to change).
export JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=${XLA_CACHE_MIN_S:-5}

caches_in() {
  if [ "${CACHES:-1}" = 1 ] && [ -f .whlcache/caches.tar.xz ] && [ ! -d "$WARP_CACHE_PATH" ]; then
    tar -xJf .whlcache/caches.tar.xz -C /tmp && say "compile caches from .whlcache: $(du -sh /tmp/warp_cache /tmp/gam_jax_xla_cache 2>/dev/null | tr '\n\t' '  ')"
  fi
}

# warp_modules: the number of modules in Warp's kernel cache (a module's folder holds its
# binaries), so a script can say how many it found carried and how many it compiled itself.
warp_modules() { find "$WARP_CACHE_PATH" -mindepth 2 -maxdepth 2 -type d 2>/dev/null | wc -l; }

# warp_new_since FILE: the module folders newer than FILE (those this call compiled).
warp_new_since() { find "$WARP_CACHE_PATH" -mindepth 2 -maxdepth 2 -type d -newer "$1" -printf '%f\n' 2>/dev/null | sort; }

caches_out() {
  [ "${CACHES:-1}" = 1 ] && [ "$WARP_CACHE_PATH" = /tmp/warp_cache ] || return 0
  local dirs sz
  for dirs in "warp_cache gam_jax_xla_cache" "warp_cache"; do
    # shellcheck disable=SC2086  # the list splits on purpose
    (cd /tmp && tar -cf - $dirs 2>/dev/null | xz -3 -T4 > "$OUT/caches.tar.xz")
    sz=$(stat -c %s "$OUT/caches.tar.xz" 2>/dev/null || echo 0)
    if [ "$sz" -le 16000000 ]; then say "compile caches returned ($dirs): caches.tar.xz, $sz bytes (carry it back in .whlcache/)"; return 0; fi
    say "caches.tar.xz of $dirs is $sz bytes, over 16 MB: not returned"; rm -f "$OUT/caches.tar.xz"
  done
}
