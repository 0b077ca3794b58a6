# The CUDA backend (issue: CUDA backend) is built here when VIGT_HAVE_CUDA is ON.
