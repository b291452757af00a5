"""Run the recipe ablation of notebook 09; see diffgesture_lite.recipe.

    python -m benchmarks.recipe [--steps 2000] [--only paper course ...]
"""

from diffgesture_lite.recipe import main

if __name__ == "__main__":
    main()
