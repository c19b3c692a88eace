# Multi-GPU / multi-node DDP. Set trainer.devices and trainer.num_nodes; launch with torchrun
# or srun (see the README). data.batch_size is the global batch, split across processes.
accelerator: gpu
devices: -1
strategy: ddp
precision: bf16-mixed
