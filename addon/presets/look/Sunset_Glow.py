import bpy
obj = bpy.context.object

obj.fclouds.material_type = 'VOLUME'
obj.fclouds.density = 4.0
obj.fclouds.edge = 0.3
obj.fclouds.albedo = (1.0, 0.85, 0.7)
obj.fclouds.emission = (0.03, 0.01, 0.0)
obj.fclouds.phase_g = 0.65
obj.fclouds.phase_g2 = -0.25
obj.fclouds.phase_blend = 0.2
obj.fclouds.texture_type = 'NOISE'
obj.fclouds.texture_mode = 'PROPORTIONAL'
obj.fclouds.noise_frequency = 0.7
obj.fclouds.noise_octaves = 5
obj.fclouds.noise_gain = 0.5
obj.fclouds.noise_lacunarity = 2.0
obj.fclouds.noise_stretch = (1.0, 1.0, 1.0)
obj.fclouds.noise_resolution = 64
