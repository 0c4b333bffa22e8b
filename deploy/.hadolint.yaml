# hadolint settings for deploy/Dockerfile and deploy/Dockerfile.cuda (used by tests/tests/deploy_images.rs).
# Every finding at style level or above fails the check; each rule ignored below says why.
failure-threshold: style
ignored:
  # DL3008 "pin versions in apt-get install": Debian and Ubuntu replace a package's version in the archive
  # with each security update and drop the old one, so an exact `pkg=version` pin breaks the build within
  # weeks. The packages installed (tini, curl, the compilers) are taken from the pinned base image's suite;
  # rebuilding the image is how security fixes arrive.
  - DL3008
