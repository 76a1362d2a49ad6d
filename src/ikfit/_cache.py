"""JAX's persistent compilation cache in the user's cache folder, so a second ``ikfit run`` of the
same kind (same skeleton, marker set, solver options and chunk length) loads the compiled scan
instead of compiling it again.

Opt-in: importing ikfit changes no JAX setting; the CLI calls :func:`enable_compilation_cache`.
The folder is ``$IKFIT_CACHE_DIR`` when set, else ``$XDG_CACHE_HOME/ikfit/jax``, else
``~/.cache/ikfit/jax``. JAX keys each entry on the program, the JAX/XLA versions and the device,
so a stale entry is never used for a different program.
"""

from __future__ import annotations

import os
from pathlib import Path

from ._errors import IkfitError

# Programs that compile faster than this are not worth a file (tiny ops compile in milliseconds).
MIN_COMPILE_SECONDS = 0.2


def cache_dir() -> Path:
    """Where the compiled programs go (see the module docstring for the order of precedence)."""
    env = os.environ.get("IKFIT_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "ikfit" / "jax"


def enable_compilation_cache(path=None) -> Path:
    """Turn on JAX's persistent compilation cache in ``path`` (default :func:`cache_dir`) for this
    process and return the folder. Safe to call more than once with the same folder."""
    import jax

    folder = Path(path).expanduser() if path is not None else cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise IkfitError(
            f"cannot create the compilation cache folder: {e.strerror}", path=folder
        ) from None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    from . import _exported

    _exported.keep_in(folder)  # and the traced programs beside, so a repeat run skips tracing
    return folder


# Each program XLA's CPU backend compiles keeps ~18 memory maps (its code and data sections) for
# as long as JAX's in-memory caches hold it: ~3,600 programs reach Linux's default limit of 65,530
# maps a process (vm.max_map_count), and the next compile segfaults inside XLA (seen after ~530
# tests in one pytest process). Past this share of the limit the in-memory caches are dropped;
# the next call of a dropped program compiles it again (or loads it from the persistent cache).
MAPS_SHARE = 0.6
# Where dropping them leaves the process past the share still (maps that are not programs: a
# long test session's modules and arrays), the next release waits until this share of the limit
# has been mapped again since, or half the way left to the limit: a release at every fit
# compiled every fit's programs again (a crowded pytest worker, 2026-12-24: 4.4-12.8 s of
# compile on a repeat fit), and a long batch worker would have done the same.
MAPS_MARGIN_SHARE = 0.1
_released_at: int | None = None  # the map count left by the last release, while past the share


def _map_counts() -> tuple[int, int] | None:
    """(memory maps this process holds, the kernel's limit), or None where /proc does not say."""
    try:
        with open("/proc/sys/vm/max_map_count") as f:
            limit = int(f.read())
        with open("/proc/self/maps", "rb") as f:
            held = sum(1 for _ in f)
    except (OSError, ValueError):
        return None
    return held, limit


def release_compiled_if_crowded(share: float = MAPS_SHARE) -> bool:
    """Drop JAX's in-memory compiled programs when this process holds more than ``share`` of the
    kernel's memory-map limit, and say whether it did. Long-lived processes that compile many
    different programs (a batch worker meeting many marker sets, a test session) call it between
    jobs; a process that compiles a few programs never reaches it. After a release that left the
    process past ``share``, the next waits for ``MAPS_MARGIN_SHARE`` of the limit mapped anew."""
    global _released_at
    counts = _map_counts()
    if counts is None:
        return False
    held, limit = counts
    if held <= share * limit:
        _released_at = None
        return False
    if _released_at is not None and held <= min(
        _released_at + MAPS_MARGIN_SHARE * limit, (_released_at + limit) / 2
    ):
        return False  # nothing much compiled since the last release: dropping it again gains nothing
    import gc

    import jax

    jax.clear_caches()
    from . import _exported

    _exported.forget()
    gc.collect()
    after = _map_counts()
    _released_at = None if after is None or after[0] <= share * after[1] else after[0]
    return True


# glibc's malloc serves an allocation below its mmap threshold from the heap, and raises that
# threshold (up to 32 MiB) each time a larger block is freed: a fit's many 1-30 MiB numpy
# temporaries (per-chunk inputs, diagnostics over the whole trial) then stay in the heap after
# they are freed and the process's resident memory grows with the trial. A fixed threshold of
# 1 MiB gives every such block back to the system when it is freed (measured 2026-12-18, a
# 40,000-frame run of 40 markers: peak RSS 838-858 -> 718-732 MiB, the same time).
# Since the text readers stopped holding a file's text (whose freed lines the next steps'
# temporaries had reused), 1 MiB made every 1-8 MiB temporary (jump detection's per-marker
# tracks, a chunk's inputs, a report's block) a fresh mapping whose pages fault in: 8 MiB, with
# the heap's top trimmed beyond 16 MiB, gives them freed memory again (2026-12-20, alternated:
# 100,000 frames x 44 markers from a TRC 24.5-26.3 -> 21.5-23.7 s, peak 550 -> 582-599 MiB; the
# hour 917 -> 946 MiB, 105 -> 89 s; the 3,976-frame full body 15.9-20.6 -> 14.4-20.5 s).
MMAP_THRESHOLD_BYTES = 8 << 20
TRIM_THRESHOLD_BYTES = 16 << 20


def return_freed_memory() -> bool:
    """Fix glibc's mmap and trim thresholds at ``MMAP_THRESHOLD_BYTES`` and
    ``TRIM_THRESHOLD_BYTES`` for this process (see above); False where the C library is not
    glibc (nothing changed)."""
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
        trim = libc.mallopt(-1, TRIM_THRESHOLD_BYTES)  # M_TRIM_THRESHOLD
        return bool(libc.mallopt(-3, MMAP_THRESHOLD_BYTES) and trim)  # M_MMAP_THRESHOLD
    except (OSError, AttributeError):
        return False
