import bpy
obj = bpy.context.object

obj.fclouds.material_type = 'VOLUME'
obj.fclouds.density = 1.2
obj.fclouds.edge = 0.8
obj.fclouds.albedo = (0.95, 0.96, 0.98)
obj.fclouds.emission = (0.0, 0.0, 0.0)
obj.fclouds.phase_g = 0.3
obj.fclouds.phase_g2 = -0.1
obj.fclouds.phase_blend = 0.1
obj.fclouds.texture_type = 'NOISE'
obj.fclouds.texture_mode = 'PROPORTIONAL'
obj.fclouds.noise_frequency = 0.3
obj.fclouds.noise_octaves = 3
obj.fclouds.noise_gain = 0.5
obj.fclouds.noise_lacunarity = 2.0
obj.fclouds.noise_stretch = (1.0, 1.0, 1.0)
obj.fclouds.noise_resolution = 48
