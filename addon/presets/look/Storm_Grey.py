import bpy
obj = bpy.context.object

obj.fclouds.material_type = 'VOLUME'
obj.fclouds.density = 12.0
obj.fclouds.edge = 0.15
obj.fclouds.albedo = (0.6, 0.62, 0.66)
obj.fclouds.emission = (0.0, 0.0, 0.0)
obj.fclouds.phase_g = 0.5
obj.fclouds.phase_g2 = -0.2
obj.fclouds.phase_blend = 0.2
obj.fclouds.texture_type = 'NOISE'
obj.fclouds.texture_mode = 'PROPORTIONAL'
obj.fclouds.noise_frequency = 0.8
obj.fclouds.noise_octaves = 6
obj.fclouds.noise_gain = 0.55
obj.fclouds.noise_lacunarity = 2.0
obj.fclouds.noise_stretch = (1.0, 1.0, 1.0)
obj.fclouds.noise_resolution = 64
