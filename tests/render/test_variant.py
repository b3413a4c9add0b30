"""The JIT backend's set-up: arrays handed to drjit kernels."""

import subprocess
import sys
import textwrap

import numpy as np

# An array of n uint32 that ends where an unreadable page begins: a kernel that reads a
# packet past its end crashes (drjit maps numpy buffers, and reads whole packets).
GUARDED = textwrap.dedent("""
    import ctypes, mmap, sys
    import numpy as np
    from sogt.render.variant import device_array, set_variant
    set_variant("llvm_ad_rgb")
    import drjit as dr, mitsuba as mi
    libc = ctypes.CDLL(None)
    page = mmap.PAGESIZE
    buffer = mmap.mmap(-1, 3 * page)
    start = ctypes.addressof(ctypes.c_char.from_buffer(buffer))
    assert libc.mprotect(ctypes.c_void_p(start + 2 * page), page, 0) == 0
    total = 0
    for n in (17, 1001, 1009):
        values = np.frombuffer(buffer, np.uint32, count=n, offset=2 * page - 4 * n)
        values[:] = np.arange(n)
        doubled = device_array(mi.UInt32, values) * 2
        dr.eval(doubled)
        assert (doubled.numpy() == 2 * np.arange(n)).all()
        total += n
    print(total)
""")


def test_device_arrays_are_never_read_past_their_end():
    done = subprocess.run([sys.executable, "-c", GUARDED], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split()[-1] == str(17 + 1001 + 1009)


def test_device_arrays_hold_a_copy_in_the_kinds_type():
    from sogt.render.variant import device_array, set_variant

    set_variant("llvm_ad_rgb")
    import mitsuba as mi

    values = np.array([1.5, 2.5, -3.0])
    array = device_array(mi.Float64, values)
    values[0] = 99.0
    assert array.numpy().tolist() == [1.5, 2.5, -3.0]
    assert device_array(mi.UInt32, np.array([[1, 2], [3, 4]], np.int64)).numpy().tolist() == [1, 2, 3, 4]
