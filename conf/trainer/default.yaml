_target_: lightning.pytorch.Trainer
default_root_dir: ${paths.output_dir}
max_epochs: 45
accelerator: auto
devices: 1
precision: ${speed.precision}   # set by the speed group (speed=bf16, speed=fast)
log_every_n_steps: 10
check_val_every_n_epoch: 1
deterministic: false
gradient_clip_val: null
accumulate_grad_batches: 1
limit_train_batches: null
limit_val_batches: null
limit_test_batches: null
fast_dev_run: false
enable_progress_bar: true
