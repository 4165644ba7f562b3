"""
Keep freed memory in the process's heap, so that the tensors of each gradient update reuse it.

glibc's malloc serves large blocks (a batch of activation maps is several MB) with ``mmap`` and returns them to the
kernel when they are freed, so every update faults in and zeroes its activation memory again: on a 2-core CPU that
kernel time was about a quarter of a training run's CPU time. Raising the mmap threshold and the trim threshold keeps
the blocks in the heap instead; a process's resident memory then stays at its high-water mark.
"""

import ctypes
import ctypes.util
import platform

# mallopt(3) parameter numbers, from glibc's malloc.h; its values are C ints.
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
INT_MAX = 2**31 - 1


def reuse_freed_memory(mmap_threshold: int = 2**30) -> bool:
    """
    Have glibc's malloc serve blocks up to ``mmap_threshold`` bytes from its heap and never give the heap back,
    for the rest of the process. ``sb3-pixgoal train``, the zoo launcher and ``benchmarks/reproduce.py`` call it;
    call it once before training from Python for the same speed. Learning is unchanged: only where memory comes
    from changes.

    :param mmap_threshold: Blocks larger than this keep glibc's mmap path.
    :return: Whether the C library took the settings: False where it is not glibc (macOS, musl), which keep
        their own allocators.
    """
    if not 0 < mmap_threshold <= INT_MAX:
        raise ValueError(f"mmap_threshold={mmap_threshold}: mallopt takes 1 to {INT_MAX} bytes (a C int).")
    if platform.libc_ver()[0] != "glibc":
        return False
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    # A trim threshold of INT_MAX (2 GiB of free heap top) means never trim in practice.
    return bool(libc.mallopt(M_MMAP_THRESHOLD, mmap_threshold)) and bool(libc.mallopt(M_TRIM_THRESHOLD, INT_MAX))
