# syntax=docker/dockerfile:1.7
# mospa on NVIDIA GPUs: `mospa run`, `mospa sweep run` and wandb agents on any machine with
# Docker and the NVIDIA Container Toolkit. Build from the repository root:
#
#   docker build -f docker/Dockerfile -t mospa:0.1.0 .
#
# Usage (docker/README.md): docker run --gpus all -v $PWD/work:/work mospa:0.1.0 run experiment=demo
# A wandb agent instead of mospa:
#   docker run --gpus all -e WANDB_API_KEY --entrypoint wandb mospa:0.1.0 agent ENTITY/PROJECT/SWEEP_ID
#
# Base: Python 3.11, as the Makefile's venv. No CUDA base image: torch's Linux wheel from PyPI
# carries its own CUDA runtime and cuDNN (nvidia-* wheels); the host gives only the driver.
FROM python:3.11.13-slim-bookworm

ENV PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    NVIDIA_VISIBLE_DEVICES=all \
    NVIDIA_DRIVER_CAPABILITIES=compute,utility

# git: run.json records the commit of the code a run used (the build context keeps .git);
# libportaudio2: the hrtf extra's slab imports sounddevice (the KEMAR renderer).
RUN apt-get update \
 && apt-get install -y --no-install-recommends git libsndfile1 libportaudio2 \
 && rm -rf /var/lib/apt/lists/*

# The Makefile's venv target ($(STAMP)), step by step: a venv, the pinned uv into it, then with
# uv the pinned torch first and the package itself with its extras.
RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
RUN pip install --quiet uv==0.13.15

# The one deliberate difference from the Makefile: which build the same torch pin resolves to.
# The development machines' pip finds a CPU wheel of torch==2.13.0 on local disk; here it comes
# from PyPI, whose Linux x86-64 wheel is the CUDA build. To pick another CUDA variant, build
# with --build-arg TORCH_INDEX=https://download.pytorch.org/whl/<variant> (e.g. cu126).
ARG TORCH_INDEX=""
RUN uv pip install --quiet --python /opt/venv/bin/python --compile-bytecode \
    ${TORCH_INDEX:+--index-url "$TORCH_INDEX"} torch==2.13.0

# Editable, as in the Makefile: mospa reads its configs/ beside the package source.
COPY . /opt/mospa
WORKDIR /opt/mospa
# librosa's numba kernels compiled once into the image (mospa.data.audio.warm: two processes
# compiling them at once on a fresh install can tear their cache).
RUN uv pip install --quiet --python /opt/venv/bin/python --compile-bytecode -e '.[dev,live,hrtf]' \
 && python -m mospa.data.audio.warm \
 && git config --system --add safe.directory /opt/mospa

# Runs, data and models live under /work (mount it): data/SAM, models/smplx, runs/ are the
# configs' relative defaults.
WORKDIR /work
ENTRYPOINT ["mospa"]
CMD ["--help"]
