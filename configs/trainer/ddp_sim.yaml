# Two CPU processes with gloo: DDP without a GPU (tests and debugging).
accelerator: cpu
devices: 2
strategy: ddp
precision: 32-true
