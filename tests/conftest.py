import os

# Dr.Jit needs LLVM >= 18; the project's set-up installs Debian's libllvm19. The backend also
# sets this itself when unset; doing it here keeps the test process consistent.
for cand in ("/usr/lib/x86_64-linux-gnu/libLLVM-19.so", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1"):
    if "DRJIT_LIBLLVM_PATH" not in os.environ and os.path.exists(cand):
        os.environ["DRJIT_LIBLLVM_PATH"] = cand
