<!-- A glass sphere (index 1.5) on a diffuse floor in front of a diffuse back wall,
     lit by one small square light (0.1 x 0.1, 1/17.5 of the Cornell box light's area)
     above and behind it: a bright caustic under the sphere. Paths from the camera reach
     the light only through the caustic's specular-diffuse-specular chain or by hitting
     the small light directly, which is what makes this scene hard for unidirectional
     path tracing. Mitsuba 3 renders this file as it is; `dcourse render` loads it too. -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <integrator type="path">
        <integer name="max_depth" value="8"/>
        <integer name="rr_depth" value="5"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0, 0.6, 3.6" target="0, -0.5, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="128"/>
            <integer name="height" value="128"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <bsdf type="diffuse" id="white">
        <rgb name="reflectance" value="0.8, 0.8, 0.8"/>
    </bsdf>
    <bsdf type="diffuse" id="grey">
        <rgb name="reflectance" value="0.5, 0.5, 0.5"/>
    </bsdf>
    <bsdf type="dielectric" id="glass">
        <float name="int_ior" value="1.5"/>
        <float name="ext_ior" value="1.0"/>
    </bsdf>

    <shape type="rectangle" id="light">
        <transform name="to_world">
            <scale x="0.05" y="0.05" z="0.05"/>
            <rotate x="1" angle="90"/>
            <translate x="0.3" y="1.2" z="-0.3"/>
        </transform>
        <ref id="white"/>
        <emitter type="area">
            <rgb name="radiance" value="400, 400, 400"/>
        </emitter>
    </shape>
    <shape type="rectangle" id="floor">
        <transform name="to_world">
            <scale value="2"/>
            <rotate x="1" angle="-90"/>
            <translate y="-1"/>
        </transform>
        <ref id="white"/>
    </shape>
    <shape type="rectangle" id="back">
        <transform name="to_world">
            <scale value="2"/>
            <translate z="-2"/>
        </transform>
        <ref id="grey"/>
    </shape>
    <shape type="sphere" id="glass_sphere">
        <point name="center" x="0" y="-0.5" z="0"/>
        <float name="radius" value="0.5"/>
        <ref id="glass"/>
    </shape>
</scene>
