"""C code generation from the traced law, and its software- and processor-in-the-loop checks.

:func:`generate` writes ``sdtrack_law.h``/``sdtrack_law.c`` from the program the simulation
runs (:mod:`sdtrack.ir.emit_c` is the emitter); :mod:`sdtrack.deploy.sil` compiles it
with the host's C compiler into the simulation's one loop; :mod:`sdtrack.deploy.pil`
cross-compiles it for a Cortex-M4 and replays that loop's samples under QEMU.
"""

from sdtrack.deploy.law import CLaw, generate

__all__ = ["CLaw", "generate"]
