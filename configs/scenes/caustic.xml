<!-- A glass sphere on a diffuse floor under a small light, in Mitsuba 3's scene format
     (dcourse render loads it; Mitsuba 3 renders this file as it is). An open scene:
     most paths leave after a few bounces, and the caustic under the sphere (light ->
     glass -> glass -> floor -> eye) is found by path tracing only when a ray through
     the sphere happens to hit the small light. -->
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
            <lookat origin="0, 1.6, 3.2" target="0, 0.3, 0" up="0, 1, 0"/>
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

    <bsdf type="diffuse" id="beige">
        <rgb name="reflectance" value="0.7, 0.62, 0.5"/>
    </bsdf>
    <bsdf type="dielectric" id="glass">
        <float name="int_ior" value="1.5"/>
        <float name="ext_ior" value="1.0"/>
    </bsdf>
    <bsdf type="diffuse" id="black">
        <rgb name="reflectance" value="0, 0, 0"/>
    </bsdf>

    <!-- the floor: a 4 x 4 square at y = 0, facing up -->
    <shape type="rectangle" id="floor">
        <transform name="to_world">
            <scale value="2"/>
            <rotate x="1" angle="-90"/>
        </transform>
        <ref id="beige"/>
    </shape>
    <shape type="sphere" id="glass_sphere">
        <point name="center" x="0" y="0.4" z="0"/>
        <float name="radius" value="0.4"/>
        <ref id="glass"/>
    </shape>
    <!-- a small square light (0.1 x 0.1) above and to the side, facing down -->
    <shape type="rectangle" id="light">
        <transform name="to_world">
            <scale value="0.05"/>
            <rotate x="1" angle="90"/>
            <translate x="0.5" y="2" z="0.3"/>
        </transform>
        <ref id="black"/>
        <emitter type="area">
            <rgb name="radiance" value="400, 380, 340"/>
        </emitter>
    </shape>
</scene>
