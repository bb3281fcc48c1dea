<!-- Spot (Keenan Crane, CC0) with its contour guidance and a head mask.
     Stylize it as the README shows (make demo). -->
<scene version="3.0.0">
    <shape type="obj" id="mesh">
        <string name="filename" value="spot_triangulated.obj"/>
        <bsdf type="diffuse">
            <texture type="bitmap" name="reflectance">
                <string name="filename" value="spot_texture.png"/>
            </texture>
        </bsdf>
    </shape>
    <!-- Guidance: dark painted contour lines in UV space; strokes flow along them. -->
    <texture type="bitmap" id="guide">
        <string name="filename" value="spot_guidance_contours.png"/>
    </texture>
    <!-- Style mask: which style goes where (white = 2nd style, black = 1st). -->
    <texture type="bitmap" id="style_mask">
        <string name="filename" value="spot_head_mask.png"/>
    </texture>
</scene>
