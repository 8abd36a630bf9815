"""The bake stage: tangent frames into a mesh, written as glTF."""
