# Ablation row "no_genre" (paper: FID 10.930), as the release's mask_genre: the genre token is
# kept (same tokens, same positions) and every clip gets genre 0, in training and sampling.
# Removing the token is the variant "no_genre_token".
model:
  mask_genre: true
