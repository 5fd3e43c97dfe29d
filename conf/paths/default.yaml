# Everything walt writes lives under `root` (override with WALT_HOME or paths.root=...).
root: ${oc.env:WALT_HOME,${walt_cwd:}/walt-outputs}
store: ${paths.root}/store        # the stage store: <stage>/<config hash>/, shared by all runs
log_dir: ${paths.root}/logs       # Hydra run and sweep folders
output_dir: ${hydra:runtime.output_dir}
openscene: ${oc.env:OPENSCENE_DATA_ROOT,${paths.root}/openscene}  # real NAVSIM: holds navsim_logs/<split>/
