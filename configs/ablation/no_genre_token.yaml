# Variant of "no_genre" (not the release's): the genre token is removed from the denoiser
# (721 tokens instead of 722).
model:
  use_genre: false
