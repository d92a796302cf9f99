# Ray sweeps: `motionnet-train -m hydra/launcher=ray_cluster seed=1,2,3` on a running Ray
# cluster (`ray start --head` on one node, `ray start --address=HEAD:6379` on the others).
# Needs the hydra-ray-launcher plugin (`pip install hydra-ray-launcher`), not installed here:
# this file is the plugin's `ray` launcher config written out, so it composes without it
# (tests/test_launchers.py) and runs once the plugin is installed.
_target_: hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher
ray:
  init:
    # "auto": join the cluster this node belongs to; RAY_ADDRESS=ray://head:10001 for a client.
    address: ${oc.env:RAY_ADDRESS,auto}
  remote:
    # Resources of one sweep point; with trainer=ddp set num_gpus = trainer.devices.
    num_gpus: 1
    num_cpus: 6
    max_calls: 1               # a fresh worker process per job: no CUDA state carried over
