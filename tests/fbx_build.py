"""A small textured, skinned, morphed FBX 7.4 ASCII scene for tests, written from the FBX layout
(Objects / Connections, ``Properties70``, KTime = 46186158000 ticks per second).

The scene: a square tower of 3 rings x 4 control points (12), 8 side quads and 2 caps, skinned to a
two-bone chain (Bone1 at the origin, Bone2 at y = 1) with weights by height, one blend shape that
pushes the top ring outward, an animation (Bone1 slides along x, Bone2 bends about z, the blend
shape's DeformPercent rises; linear keys over 1 s), a Lambert material and, optionally, a diffuse
texture: a file next to the FBX (``RelativeFilename``) or embedded (``Video`` ``Content``, base64).

UVs are per polygon vertex (FBX ``ByPolygonVertex`` / ``IndexToDirect``), with V pointing up (the
FBX / Maya / 3ds Max convention: (0, 0) is the image's bottom-left corner): the sides are one strip
u = c / 4, v = 0.25 + 0.25 · ring (a seam where side 3 meets side 0: u = 1 vs u = 0), the caps two
islands of their own. ``UV`` and ``UV_INDEX`` below are the file's own numbers.
"""
from __future__ import annotations

import base64

import numpy as np

KTIME = 46186158000
CORNERS = np.array([[-0.5, 0.5], [0.5, 0.5], [0.5, -0.5], [-0.5, -0.5]])   # (x, z), counter-clockwise from +y


def tower():
    P = np.array([[x, r, z] for r in range(3) for x, z in CORNERS], np.float64)
    faces = [[4 * r + c, 4 * r + (c + 1) % 4, 4 * (r + 1) + (c + 1) % 4, 4 * (r + 1) + c]
             for r in range(2) for c in range(4)]
    faces += [[0, 3, 2, 1], [8, 9, 10, 11]]            # bottom (normal -y), top (+y)
    strip = [[c / 4, 0.25 + 0.25 * r] for r in range(3) for c in range(5)]                  # 15
    bottom = [[0.1 + 0.1 * x, 0.1 + 0.1 * z] for x, z in CORNERS]                 # 4
    top = [[0.5 + 0.4 * x, 0.9 + 0.1 * z] for x, z in CORNERS]                               # 4
    uv = np.array(strip + bottom + top, np.float64)
    uvi = [[5 * r + c, 5 * r + c + 1, 5 * (r + 1) + c + 1, 5 * (r + 1) + c] for r in range(2) for c in range(4)]
    uvi += [[15 + 0, 15 + 3, 15 + 2, 15 + 1], [19 + 0, 19 + 1, 19 + 2, 19 + 3]]
    return P, faces, uv, uvi


POSITIONS, FACES, UV, UV_INDEX = tower()
# Bone2's weight by height (0 at y = 0, 1 at y = 2); Bone1 gets the rest
W2 = np.clip(POSITIONS[:, 1] / 2, 0, 1)
MORPH = np.zeros((12, 3))
MORPH[8:, [0, 2]] = CORNERS * 0.6                        # the top ring pushed outward


def _arr(name, values, fmt="{:.9g}", indent="\t\t"):
    v = list(values)
    return f"{indent}{name}: *{len(v)} {{\n{indent}\ta: {','.join(fmt.format(x) for x in v)}\n{indent}}}\n"


def _model(oid, name, kind, t=(0, 0, 0)):
    return (f'\tModel: {oid}, "Model::{name}", "{kind}" {{\n\t\tVersion: 232\n\t\tProperties70:  {{\n'
            f'\t\t\tP: "Lcl Translation", "Lcl Translation", "", "A",{t[0]},{t[1]},{t[2]}\n'
            f'\t\t}}\n\t\tShading: T\n\t\tCulling: "CullingOff"\n\t}}\n')


def _curve(oid, values, times=(0.0, 1.0)):
    return (f'\tAnimationCurve: {oid}, "AnimCurve::", "" {{\n\t\tDefault: {values[0]}\n\t\tKeyVer: 4008\n'
            + _arr("KeyTime", [int(round(t * KTIME)) for t in times], "{:d}")
            + _arr("KeyValueFloat", values)
            + _arr("KeyAttrFlags", [4], "{:d}")                  # linear interpolation
            + _arr("KeyAttrDataFloat", [0, 0, 0, 0])
            + _arr("KeyAttrRefCount", [len(times)], "{:d}") + "\t}\n")


def _matrix(t):
    m = np.eye(4)
    m[3, :3] = t                                          # FBX stores matrices column by column
    return m.ravel()


def write_tower(path, texture=None, png=None, rel_name="tower_skin.png", diffuse=(0.9, 0.8, 0.7), factor=1.0,
                filename=None, unit_scale=100, caps_png=None):
    """Write the scene to ``path``. ``texture``: None, ``"adjacent"`` (a Texture + Video naming
    ``rel_name``; write the PNG yourself) or ``"embedded"`` (the PNG bytes ``png`` in the Video's
    Content). ``filename`` overrides the absolute FileName written (default: rel_name);
    ``unit_scale`` is the file's UnitScaleFactor (centimetres per unit). ``caps_png``: the two caps
    get a second material ("capMat", faces 8 and 9, ``LayerElementMaterial`` ByPolygon) whose
    texture is these PNG bytes, embedded."""
    P, faces, uv, uvi = POSITIONS, FACES, UV, UV_INDEX
    pvi = [v for f in faces for v in f[:-1] + [-f[-1] - 1]]
    o = ["; FBX 7.4.0 project file\n", "FBXHeaderExtension:  {\n\tFBXHeaderVersion: 1003\n\tFBXVersion: 7400\n",
         '\tCreator: "skelanim tests fbx_build"\n}\n',
         "GlobalSettings:  {\n\tVersion: 1000\n\tProperties70:  {\n"
         '\t\tP: "UpAxis", "int", "Integer", "",1\n\t\tP: "UpAxisSign", "int", "Integer", "",1\n'
         '\t\tP: "FrontAxis", "int", "Integer", "",2\n\t\tP: "FrontAxisSign", "int", "Integer", "",1\n'
         '\t\tP: "CoordAxis", "int", "Integer", "",0\n\t\tP: "CoordAxisSign", "int", "Integer", "",1\n'
         f'\t\tP: "UnitScaleFactor", "double", "Number", "",{unit_scale}\n'
         '\t\tP: "TimeMode", "enum", "", "",6\n\t}\n}\n', "Objects:  {\n"]
    o.append('\tGeometry: 100, "Geometry::Tower", "Mesh" {\n' + _arr("Vertices", P.ravel())
             + _arr("PolygonVertexIndex", pvi, "{:d}") + "\t\tGeometryVersion: 124\n"
             '\t\tLayerElementUV: 0 {\n\t\t\tVersion: 101\n\t\t\tName: "map1"\n'
             '\t\t\tMappingInformationType: "ByPolygonVertex"\n\t\t\tReferenceInformationType: "IndexToDirect"\n'
             + _arr("UV", uv.ravel(), indent="\t\t\t") + _arr("UVIndex", [i for f in uvi for i in f], "{:d}", "\t\t\t")
             + "\t\t}\n"
             '\t\tLayerElementMaterial: 0 {\n\t\t\tVersion: 101\n\t\t\tName: ""\n'
             f'\t\t\tMappingInformationType: "{"ByPolygon" if caps_png else "AllSame"}"\n'
             '\t\t\tReferenceInformationType: "IndexToDirect"\n'
             + _arr("Materials", [0] * 8 + [1] * 2 if caps_png else [0], "{:d}", "\t\t\t") + "\t\t}\n"
             '\t\tLayer: 0 {\n\t\t\tVersion: 100\n'
             '\t\t\tLayerElement:  {\n\t\t\t\tType: "LayerElementUV"\n\t\t\t\tTypedIndex: 0\n\t\t\t}\n'
             '\t\t\tLayerElement:  {\n\t\t\t\tType: "LayerElementMaterial"\n\t\t\t\tTypedIndex: 0\n\t\t\t}\n'
             "\t\t}\n\t}\n")
    o.append(_model(200, "Tower", "Mesh"))
    o.append(_model(300, "Bone1", "LimbNode"))
    o.append(_model(301, "Bone2", "LimbNode", (0, 1, 0)))
    o.append('\tNodeAttribute: 310, "NodeAttribute::", "LimbNode" {\n\t\tTypeFlags: "Skeleton"\n\t}\n')
    o.append('\tNodeAttribute: 311, "NodeAttribute::", "LimbNode" {\n\t\tTypeFlags: "Skeleton"\n\t}\n')
    o.append('\tDeformer: 400, "Deformer::Skin", "Skin" {\n\t\tVersion: 101\n\t\tLink_DeformAcuracy: 50\n'
             '\t\tSkinningType: "Linear"\n\t}\n')
    for k, (w, t) in enumerate(((1 - W2, (0, 0, 0)), (W2, (0, 1, 0)))):
        o.append(f'\tDeformer: {401 + k}, "SubDeformer::Bone{k + 1}", "Cluster" {{\n\t\tVersion: 100\n'
                 + _arr("Indexes", range(12), "{:d}") + _arr("Weights", w)
                 + _arr("Transform", _matrix(-np.asarray(t, float))) + _arr("TransformLink", _matrix(t)) + "\t}\n")
    o.append('\tGeometry: 500, "Geometry::Flare", "Shape" {\n\t\tVersion: 100\n'
             + _arr("Indexes", range(8, 12), "{:d}") + _arr("Vertices", MORPH[8:].ravel())
             + _arr("Normals", np.zeros(12)) + "\t}\n")
    o.append('\tDeformer: 501, "Deformer::Shapes", "BlendShape" {\n\t\tVersion: 100\n\t}\n')
    o.append('\tDeformer: 502, "SubDeformer::Flare", "BlendShapeChannel" {\n\t\tVersion: 100\n'
             '\t\tDeformPercent: 0\n' + _arr("FullWeights", [100]) + "\t}\n")
    o.append(f'\tMaterial: 600, "Material::towerMat", "" {{\n\t\tVersion: 102\n\t\tShadingModel: "lambert"\n'
             f'\t\tMultiLayer: 0\n\t\tProperties70:  {{\n'
             f'\t\t\tP: "DiffuseColor", "Color", "", "A",{diffuse[0]},{diffuse[1]},{diffuse[2]}\n'
             f'\t\t\tP: "DiffuseFactor", "Number", "", "A",{factor}\n\t\t}}\n\t}}\n')
    if texture:
        fn = filename if filename is not None else rel_name
        o.append(f'\tVideo: 700, "Video::towerTex", "Clip" {{\n\t\tType: "Clip"\n'
                 f'\t\tProperties70:  {{\n\t\t\tP: "Path", "KString", "XRefUrl", "", "{fn}"\n\t\t}}\n'
                 f'\t\tUseMipMap: 0\n\t\tFilename: "{fn}"\n\t\tRelativeFilename: "{rel_name}"\n')
        if texture == "embedded":
            o.append(f'\t\tContent: , "{base64.b64encode(png).decode()}"\n')
        o.append("\t}\n")
        o.append(f'\tTexture: 701, "Texture::towerTex", "" {{\n\t\tType: "TextureVideoClip"\n\t\tVersion: 202\n'
                 f'\t\tTextureName: "Texture::towerTex"\n\t\tMedia: "Video::towerTex"\n'
                 f'\t\tFileName: "{fn}"\n\t\tRelativeFilename: "{rel_name}"\n'
                 f'\t\tModelUVTranslation: 0,0\n\t\tModelUVScaling: 1,1\n\t}}\n')
    if caps_png:
        o.append('\tMaterial: 610, "Material::capMat", "" {\n\t\tVersion: 102\n\t\tShadingModel: "lambert"\n'
                 '\t\tProperties70:  {\n\t\t\tP: "DiffuseColor", "Color", "", "A",0.1,0.1,0.1\n\t\t}\n\t}\n')
        o.append(f'\tVideo: 710, "Video::capTex", "Clip" {{\n\t\tType: "Clip"\n\t\tRelativeFilename: "caps.png"\n'
                 f'\t\tContent: , "{base64.b64encode(caps_png).decode()}"\n\t}}\n')
        o.append('\tTexture: 711, "Texture::capTex", "" {\n\t\tType: "TextureVideoClip"\n\t\tVersion: 202\n'
                 '\t\tMedia: "Video::capTex"\n\t\tRelativeFilename: "caps.png"\n\t}\n')
    o.append('\tAnimationStack: 800, "AnimStack::Take 001", "" {\n\t\tProperties70:  {\n'
             f'\t\t\tP: "LocalStart", "KTime", "Time", "",0\n\t\t\tP: "LocalStop", "KTime", "Time", "",{KTIME}\n'
             f'\t\t\tP: "ReferenceStart", "KTime", "Time", "",0\n\t\t\tP: "ReferenceStop", "KTime", "Time", "",{KTIME}\n'
             "\t\t}\n\t}\n")
    o.append('\tAnimationLayer: 801, "AnimLayer::BaseLayer", "" {\n\t}\n')
    o.append('\tAnimationCurveNode: 810, "AnimCurveNode::T", "" {\n\t\tProperties70:  {\n'
             '\t\t\tP: "d|X", "Number", "", "A",0\n\t\t\tP: "d|Y", "Number", "", "A",0\n'
             '\t\t\tP: "d|Z", "Number", "", "A",0\n\t\t}\n\t}\n')
    o.append('\tAnimationCurveNode: 811, "AnimCurveNode::R", "" {\n\t\tProperties70:  {\n'
             '\t\t\tP: "d|X", "Number", "", "A",0\n\t\t\tP: "d|Y", "Number", "", "A",0\n'
             '\t\t\tP: "d|Z", "Number", "", "A",0\n\t\t}\n\t}\n')
    o.append('\tAnimationCurveNode: 812, "AnimCurveNode::DeformPercent", "" {\n\t\tProperties70:  {\n'
             '\t\t\tP: "d|DeformPercent", "Number", "", "A",0\n\t\t}\n\t}\n')
    o.append(_curve(820, [0.0, 0.5]) + _curve(821, [0.0, 60.0]) + _curve(822, [0.0, 100.0]))
    o.append("}\nConnections:  {\n")
    links = [("OO", 200, 0), ("OO", 300, 0), ("OO", 301, 300), ("OO", 310, 300), ("OO", 311, 301),
             ("OO", 100, 200), ("OO", 600, 200), ("OO", 400, 100), ("OO", 401, 400), ("OO", 402, 400),
             ("OO", 300, 401), ("OO", 301, 402), ("OO", 501, 100), ("OO", 502, 501), ("OO", 500, 502),
             ("OO", 801, 800), ("OO", 810, 801), ("OO", 811, 801), ("OO", 812, 801)]
    o += [f'\tC: "{a}",{b},{c}\n' for a, b, c in links]
    o += ['\tC: "OP",810,300, "Lcl Translation"\n', '\tC: "OP",811,301, "Lcl Rotation"\n',
          '\tC: "OP",812,502, "DeformPercent"\n', '\tC: "OP",820,810, "d|X"\n', '\tC: "OP",821,811, "d|Z"\n',
          '\tC: "OP",822,812, "d|DeformPercent"\n']
    if texture:
        o += ['\tC: "OO",700,701\n', '\tC: "OP",701,600, "DiffuseColor"\n']
    if caps_png:
        o += ['\tC: "OO",610,200\n', '\tC: "OO",710,711\n', '\tC: "OP",711,610, "DiffuseColor"\n']
    o.append("}\n")
    with open(path, "w") as f:
        f.write("".join(o))
    return path


def stripes_png(h=16, w=16):
    """An RGBA image whose top half (rows 0 .. h/2) is red and bottom half blue, with a green
    column at the left edge: (H, W, 4) uint8 and its PNG bytes."""
    import io
    from PIL import Image
    img = np.zeros((h, w, 4), np.uint8)
    img[..., 3] = 255
    img[: h // 2, :, 0] = 230
    img[h // 2:, :, 2] = 230
    img[:, 0, 1] = 200
    b = io.BytesIO()
    Image.fromarray(img, "RGBA").save(b, format="PNG")
    return img, b.getvalue()
