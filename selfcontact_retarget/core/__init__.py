"""Pure numpy core: the model, the maths and the file formats. Never imports bpy or mathutils."""
