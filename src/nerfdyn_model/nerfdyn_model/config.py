"""Model configurations: the paper's sizes (``paper``), the CPU default (``cpu``: the volume decoder with
the silhouette loss) and the CPU sizes with the paper's MLP decoder (``cpu_mlp``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

from nerfdyn_common.cell import WORKSPACE_MAX, WORKSPACE_MIN


@dataclass(frozen=True)
class AutoencoderConfig:
    """Encoder Ω, conditional NeRF f and renderer settings (meters, pixels).

    The workspace box X and its voxel grid X_h (``grid`` = (D, H, W) voxels along z, y, x) are the
    same for every object. ``nerf_input='object_relative'`` feeds the NeRF x minus the object's
    visual-hull center (a departure from the paper, docs/design.md); ``'absolute'`` is the paper's.
    ``phi_input='object_centered'`` gives Φ y_j on X_h translated so that the object's visual-hull
    center sits at the workspace center (the paper: X_h itself, ``'workspace'``), so Φ's dense layers
    see every object in the same place and translations leave z unchanged. ``phi_extent`` (x, y, z) m
    shrinks that grid to a box of this size around the center (the same ``grid`` voxels, finer); empty:
    the workspace's size.
    ``image_features`` > 0 gives E a small per-view CNN (three 3 × 3 convolutions of that width, a 7 × 7
    pixel neighbourhood) whose features are read at each point's projection beside its color (pixel-aligned
    features, a departure: the paper's E reads the color alone, ``0``).
    ``mask_channel`` adds the fraction of views whose mask contains a voxel as one more Φ input channel.
    ``hull_culling`` multiplies each object's density by the indicator of its visual-hull box (the
    renderer then only evaluates the NeRF inside it).

    The object field f(x, z): ``decoder='mlp'`` is the paper's conditional NeRF, with z entering
    once at its input (``nerf_conditioning='input'``) or FiLM-modulating every hidden layer
    (``'film'``); ``decoder='volume'`` decodes z once into an object-local RGB-σ voxel grid
    (``volume_grid`` (D, H, W) voxels over ``volume_extent`` (x, y, z) m around the object's center)
    with 3D transposed convolutions and reads f by trilinear sampling (a departure, docs/design.md).
    ``silhouette_weight`` λ adds λ · BCE(A_j, M_j) of each object's share of the rendered opacity
    against its own mask; ``background_rays`` is the fraction of a step's rays drawn outside the
    dilated union mask (target: black, no object).
    """

    name: str = 'cpu_mlp'
    image_size: tuple[int, int] = (64, 64)            # (W, H) the model sees; inputs are resized
    workspace_min: tuple[float, float, float] = WORKSPACE_MIN     # the cell's workspace box X
    workspace_max: tuple[float, float, float] = WORKSPACE_MAX
    grid: tuple[int, int, int] = (8, 32, 32)
    # encoder E
    coord_features: int = 32
    encoder_hidden: tuple[int, ...] = (128, 128)
    feature_dim: int = 32                              # n_o (paper 64)
    image_features: int = 0                            # per-view CNN feature channels read beside the color
    # volume encoder Φ
    phi_channels: tuple[int, int, int] = (16, 32, 64)
    phi_strides: tuple[int, int, int] = (1, 2, 2)
    phi_dense: tuple[int, ...] = (300, 300, 300)
    latent_dim: int = 64                               # k
    mask_channel: bool = True
    phi_input: str = 'workspace'                       # or 'object_centered' (X_h around the object)
    phi_extent: tuple[float, ...] = ()                 # object_centered: (x, y, z) m of Φ's grid; () = X
    # NeRF f
    nerf_lift: int = 64
    nerf_hidden: tuple[int, ...] = (256, 256, 256)
    positional_frequencies: int = 4
    nerf_input: str = 'object_relative'
    nerf_conditioning: str = 'input'                   # or 'film' (z modulates every hidden layer)
    decoder: str = 'mlp'                               # or 'volume' (z -> voxel grid, trilinear reads)
    volume_grid: tuple[int, int, int] = (24, 32, 32)   # (D, H, W) voxels of the decoded volume
    volume_extent: tuple[float, float, float] = (0.14, 0.14, 0.12)   # (x, y, z) m, centered on the object
    volume_channels: tuple[int, ...] = (128, 64, 32)   # transposed-conv widths; each doubles the size
    volume_density_scale: float = 100.0                # σ = scale · softplus(raw + shift), 1/m
    volume_density_shift: float = -4.0
    # rendering and training
    samples_per_ray: int = 32
    rays_per_step: int = 1024
    scenes_per_step: int = 1                           # frames whose rays share a step (rays split evenly)
    target_views_per_step: int = 2                     # views whose rays share one encoding
    mask_dilation: int = 2                             # pixels added around the union mask
    hull_culling: bool = True
    hull_min_views: int = 2
    bf16: bool = False                                 # encoder + NeRF in bf16: 1.3x faster with AMX, 5x slower on AVX2
    density_threshold: float = 2.0                     # κ: occupancy = [σ > κ]
    learning_rate: float = 5e-4
    warmup_steps: int = 0                              # linear learning-rate warm-up
    grad_clip: float = 0.0                             # max gradient norm (0: no clipping)
    holdout_view_probability: float = 0.5
    silhouette_weight: float = 0.0                     # λ of the per-object silhouette BCE
    background_rays: float = 0.0                       # share of rays outside the dilated union mask

    def __post_init__(self) -> None:
        if self.nerf_input not in ('absolute', 'object_relative'):
            raise ValueError(f"nerf_input must be 'absolute' or 'object_relative', got {self.nerf_input!r}")
        if self.phi_input not in ('workspace', 'object_centered'):
            raise ValueError(f"phi_input must be 'workspace' or 'object_centered', got {self.phi_input!r}")
        if self.phi_extent and (self.phi_input != 'object_centered' or len(self.phi_extent) != 3
                                or min(self.phi_extent) <= 0):
            raise ValueError(f"phi_extent must be empty or 3 positive sizes (m) with phi_input='object_centered', "
                             f'got {self.phi_extent} with {self.phi_input!r}')
        if self.nerf_conditioning not in ('input', 'film'):
            raise ValueError(f"nerf_conditioning must be 'input' or 'film', got {self.nerf_conditioning!r}")
        if self.decoder not in ('mlp', 'volume'):
            raise ValueError(f"decoder must be 'mlp' or 'volume', got {self.decoder!r}")
        if self.decoder == 'volume':
            if self.nerf_input != 'object_relative':
                raise ValueError("decoder='volume' is object-local: it needs nerf_input='object_relative'")
            up = 2 ** len(self.volume_channels)
            if len(self.volume_grid) != 3 or any(s % up or s < up for s in self.volume_grid):
                raise ValueError(f'volume_grid {self.volume_grid} must be 3 multiples of 2^len(volume_channels) '
                                 f'= {up}')
            if len(self.volume_extent) != 3 or min(self.volume_extent) <= 0:
                raise ValueError(f'volume_extent must be 3 positive sizes (m), got {self.volume_extent}')
        if not 0.0 <= self.background_rays < 1.0 or self.silhouette_weight < 0:
            raise ValueError('background_rays must be in [0, 1) and silhouette_weight >= 0')
        if self.image_features < 0:
            raise ValueError(f'image_features must be >= 0, got {self.image_features}')
        if len(self.grid) != 3 or min(self.grid) < 4:
            raise ValueError(f'grid must be 3 sizes >= 4, got {self.grid}')
        if len(self.phi_channels) != len(self.phi_strides):
            raise ValueError(f'phi_channels {self.phi_channels} and phi_strides {self.phi_strides} '
                             'need the same length')
        if self.samples_per_ray < 2 or self.rays_per_step < 1:
            raise ValueError('samples_per_ray >= 2 and rays_per_step >= 1 required')
        if not 1 <= self.scenes_per_step <= self.rays_per_step:
            raise ValueError(f'scenes_per_step must be in [1, rays_per_step], got {self.scenes_per_step}')

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> AutoencoderConfig:
        known = {f.name for f in fields(AutoencoderConfig)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f'unknown autoencoder config fields {unknown} (this nerfdyn knows {sorted(known)})')
        typed = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return AutoencoderConfig(**typed)


PAPER = AutoencoderConfig(
    name='paper', grid=(10, 40, 40), feature_dim=64, phi_channels=(128, 128, 128), nerf_hidden=(300, 300, 300),
    positional_frequencies=0, nerf_input='absolute', mask_channel=False, hull_culling=False, bf16=False,
    holdout_view_probability=0.0, target_views_per_step=1,
)
CPU_MLP = AutoencoderConfig()
# what learns best on two CPU cores at equal CPU time (benchmarks/model/learning_curve.py): Φ on a grid
# around each object (16 x 16 x 10 cm: 0.5 cm voxels where the workspace's would be 1.25 cm), the volume
# decoder, the per-object silhouette loss and rays off the objects
CPU = replace(CPU_MLP, name='cpu', phi_input='object_centered', phi_extent=(0.16, 0.16, 0.1), decoder='volume',
              silhouette_weight=0.1, background_rays=0.1)
CONFIGS = {'paper': PAPER, 'cpu': CPU, 'cpu_mlp': CPU_MLP}


def named_config(name: str, **overrides) -> AutoencoderConfig:
    """``paper`` or ``cpu``, with field overrides (e.g. ``rays_per_step=256``)."""
    if name not in CONFIGS:
        raise ValueError(f'unknown config {name!r}; choose from {sorted(CONFIGS)}')
    unknown = sorted(set(overrides) - {f.name for f in fields(AutoencoderConfig)})
    if unknown:
        raise ValueError(f'unknown autoencoder config fields {unknown}')
    return replace(CONFIGS[name], **overrides)
