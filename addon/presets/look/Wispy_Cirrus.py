import bpy
obj = bpy.context.object

obj.fclouds.material_type = 'VOLUME'
obj.fclouds.density = 6.0
obj.fclouds.edge = 0.6
obj.fclouds.albedo = (0.97, 0.97, 1.0)
obj.fclouds.emission = (0.0, 0.0, 0.0)
obj.fclouds.phase_g = 0.7
obj.fclouds.phase_g2 = -0.2
obj.fclouds.phase_blend = 0.1
obj.fclouds.texture_type = 'NOISE'
obj.fclouds.texture_mode = 'INVERSE'
obj.fclouds.noise_frequency = 1.5
obj.fclouds.noise_octaves = 4
obj.fclouds.noise_gain = 0.6
obj.fclouds.noise_lacunarity = 2.0
obj.fclouds.noise_stretch = (4.0, 1.0, 1.0)
obj.fclouds.noise_resolution = 64
