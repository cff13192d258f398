"""Training data and training beyond one process: Ray tasks for `rpnn datagen --ray`
(ray_datagen), torch.distributed for `rpnn train` under torchrun (distributed).
Ray is the optional [cluster] extra; nothing here imports it until it is used."""
