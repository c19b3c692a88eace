# One or more GPUs on one machine; add trainer.devices=N for several (DDP is picked for you).
accelerator: gpu
devices: 1
precision: bf16-mixed
