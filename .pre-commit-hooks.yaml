# pre-commit (https://pre-commit.com) hooks of this repository. In a project's
# .pre-commit-config.yaml:
#
#   - repo: <this repository's URL>
#     rev: <a tag or commit>
#     hooks:
#       - id: tangentbake-validate
#         args: [--strict]          # optional: warnings fail the commit too
#
# The hook runs `tangentbake validate` on the changed normal maps (files named *normal*, *_n,
# *_nrm, *_norm, *_nor with an image extension validate reads) and glTF/GLB assets: a commit
# adding a map with its green channel flipped, sRGB damage or broken tangents fails (exit 1),
# with the findings and their fix commands on the terminal. docs/validate.md#pre-commit.
- id: tangentbake-validate
  name: tangentbake validate
  description: Check changed normal maps and glTF/GLB assets with tangentbake validate (green convention, sRGB damage, tangents).
  entry: tangentbake validate -q
  language: python
  files: (?i)(\.(gltf|glb)|(normal[^/]*|_nrm|_norm|_nor|_n)\.(png|tga|tif|tiff|exr|dds|ktx2|jpg|jpeg|webp))$
  types: [file]
  pass_filenames: true
  minimum_pre_commit_version: "3.0.0"
