<!-- Bob (Keenan Crane, CC0), a duck-shaped ring (genus 1), with generated spiral guidance
     made with the guidance generator: see scenes/README.md. -->
<scene version="3.0.0">
    <shape type="obj" id="mesh">
        <string name="filename" value="bob_tri.obj"/>
        <bsdf type="diffuse">
            <texture type="bitmap" name="reflectance">
                <string name="filename" value="bob_diffuse.png"/>
            </texture>
        </bsdf>
    </shape>
    <texture type="bitmap" id="guide">
        <string name="filename" value="bob_guidance_spirals.png"/>
    </texture>
</scene>
