# Dr.Jit needs LLVM >= 18 (the project's set-up installs Debian's libllvm19). The project's one
# finder points DRJIT_LIBLLVM_PATH at it before any test imports drjit or mitsuba, so the whole
# test process loads the same libLLVM whichever test imports drjit first.
from renderers.llvm import configure_llvm_path

configure_llvm_path()

# A suite started in the background of a non-interactive shell (`cmd &`, nohup, some CI runners)
# inherits SIGINT ignored, which Python then keeps, and exec passes on to every subprocess. The
# Ctrl-C tests (tests/test_checkpoint.py, the CLIs' interrupt tests) need the terminal's behaviour:
# Python's own handler here, the default disposition in the children it starts.
import signal  # noqa: E402

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
