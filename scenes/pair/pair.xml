<!-- Spot and Bob (Keenan Crane, CC0) side by side on a ground plane: two textured shapes,
     stylized together from the same views, and an untextured ground that only occludes.
     Each shape's guidance texture has the id guide_<shape id>. -->
<scene version="3.0.0">
    <shape type="obj" id="spot">
        <string name="filename" value="../spot/spot_triangulated.obj"/>
        <transform name="to_world">
            <translate x="-0.75"/>
        </transform>
        <bsdf type="diffuse">
            <texture type="bitmap" name="reflectance">
                <string name="filename" value="../spot/spot_texture.png"/>
            </texture>
        </bsdf>
    </shape>
    <shape type="obj" id="bob">
        <string name="filename" value="../bob/bob_tri.obj"/>
        <transform name="to_world">
            <scale value="0.7"/>
            <translate x="0.75" y="-0.379" z="0.1"/>
        </transform>
        <bsdf type="diffuse">
            <texture type="bitmap" name="reflectance">
                <string name="filename" value="../bob/bob_diffuse.png"/>
            </texture>
        </bsdf>
    </shape>
    <!-- The ground: no texture, so it is never stylized; it hides the shapes from below. -->
    <shape type="rectangle" id="ground">
        <transform name="to_world">
            <scale value="2.2"/>
            <rotate x="1" angle="-90"/>
            <translate y="-0.737"/>
        </transform>
        <bsdf type="diffuse"/>
    </shape>
    <texture type="bitmap" id="guide_spot">
        <string name="filename" value="../spot/spot_guidance_contours.png"/>
    </texture>
    <texture type="bitmap" id="guide_bob">
        <string name="filename" value="../bob/bob_guidance_spirals.png"/>
    </texture>
</scene>
