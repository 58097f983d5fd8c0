"""The numpy form of the scheme's step maths, as it was before it was compiled: the oracle the compiled
kernels of ftc_core.scheme are tested against (tests/core/test_compiled_vs_oracle.py). Not used by the product."""
