# Ablation row "no_genre": no motion-genre token (paper: FID 10.930).
model:
  use_genre: false
