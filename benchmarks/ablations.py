"""Run the supplementary's ablations (Tables 2 and 3) at tiny scale; see diffgesture_lite.ablations.

    python -m benchmarks.ablations [--steps 1000] [--only 100 010 gru ...]
"""

from diffgesture_lite.ablations import main

if __name__ == "__main__":
    main()
