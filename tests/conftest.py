# Dr.Jit needs LLVM >= 18 (the project's set-up installs Debian's libllvm19). The project's one
# finder points DRJIT_LIBLLVM_PATH at it before any test imports drjit or mitsuba, so the whole
# test process loads the same libLLVM whichever test imports drjit first.
from renderers.llvm import configure_llvm_path

configure_llvm_path()
