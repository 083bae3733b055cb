# Outputs go under the current directory (or $CARIFACE_OUTPUT); nothing is relative to the repository.
log_dir: ${oc.env:CARIFACE_OUTPUT,outputs}
output_dir: ${hydra:runtime.output_dir}
