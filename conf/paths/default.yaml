# Everything a job writes lives under root_dir (default: where you launch from).
root_dir: ${oc.env:MOTIONNET_HOME,${hydra:runtime.cwd}}
data_dir: ${paths.root_dir}/data_cache
run_dir: ${paths.root_dir}/runs
output_dir: ${hydra:runtime.output_dir}
