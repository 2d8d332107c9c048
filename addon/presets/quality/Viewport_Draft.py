import bpy
scene = bpy.context.scene
scene.fclouds.quality_preset = 'CUSTOM'

scene.fclouds.tolerance = 0.05
scene.fclouds.samples_per_pixel = 1
scene.fclouds.transmittance_epsilon = 0.02
scene.fclouds.use_max_step = False
scene.fclouds.max_step = 0.5
scene.fclouds.jitter = True
scene.fclouds.leaf_tile = 'AUTO'
