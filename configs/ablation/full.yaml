# Ablation row "full": the experiment as it is (the paper's full MOSPA model, FID 7.981).
# Each file in configs/ablation/ is merged at the root after the experiment and changes exactly
# one thing; rows are written for experiment=paper (the full feature list). See docs/sweeps.md.
