//! Which sensor a data stream comes from, from its first valid packets: the product byte, the bank
//! layout of the blocks and the spacing of the packet timestamps.
//!
//! A product byte alone does not name the model (some VLP-16 firmware sends 0x21, the HDL-32E's
//! id), so for the 16/32-laser models the packet spacing decides: VLP-16 1327 us, VLP-32C 664 us,
//! HDL-32E 553 us in single-return mode, half that in dual. The bank layout names the HDL-64E and
//! the VLS-128 on its own. [`StreamEvidence::check`] tests a configured model against the
//! evidence; [`StreamEvidence::identify`] picks one when none is configured.
//!
//! A few bad packets decide nothing. Packets that fail validation are skipped, and a spacing is
//! measured only between packets adjacent in the stream (a skipped data packet in between would
//! double it). The product byte and return mode are the majority's, a model fits the spacing when
//! most spacings fit it. Evidence that agrees gives the verdict after [`IDENTIFY_PACKETS`] valid
//! packets; evidence that disagrees (or names no model) gives it only after [`IDENTIFY_WINDOW`].

use core::fmt;

use super::model::{BankLayout, SensorModel};
use super::packet::{Bank, DataPacket, ProductId, ReturnMode, MICROS_PER_HOUR};

/// Valid packets before a verdict that agrees with the evidence (four timestamp spacings).
pub const IDENTIFY_PACKETS: u32 = 5;

/// Valid packets after which the verdict is given on whatever the evidence says: a stream is
/// refused only after this many (66 ms of a VLP-16, 8 ms of a VLS-128).
pub const IDENTIFY_WINDOW: u32 = 50;

/// Spacings between adjacent packets the spacing rule needs.
const MIN_SPACINGS: usize = IDENTIFY_PACKETS as usize - 1;

/// Relative tolerance on the packet spacing.
const SPACING_TOLERANCE: f32 = 0.1;

/// Spacings longer than this are not consecutive packets of a running sensor (us).
const MAX_SPACING_US: u32 = 100_000;

/// 16/32-laser models, told apart by the packet spacing (then the product byte).
const UPPER_BANK_MODELS: [SensorModel; 4] =
    [SensorModel::Vlp16, SensorModel::Vlp16HiRes, SensorModel::Vlp32c, SensorModel::Hdl32e];

/// A packet's product byte and whether it is dual return.
type Signature = (u8, bool);

/// What the first valid packets of a stream say about its sensor.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StreamEvidence {
    packets: u32,
    /// The majority signature so far (Boyer-Moore vote) and its lead.
    signature: Option<Signature>,
    lead: u32,
    layout: Option<BankLayout>,
    /// The previous packet's timestamp, while no invalid packet came after it.
    last_timestamp: Option<u32>,
    /// Spacings between adjacent valid packets (us) and whether the later one was dual return.
    spacings: Vec<(u32, bool)>,
}

/// The stream contradicts the configured model.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelMismatch {
    /// The configured model.
    pub configured: SensorModel,
    /// What contradicts it.
    pub(crate) reason: String,
    /// What the stream says, in words.
    pub(crate) evidence: String,
    /// The model the stream fits, if one does.
    pub fits: Option<SensorModel>,
}

impl fmt::Display for ModelMismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "the stream is not from a {}: {} ({})", self.configured.name(), self.reason, self.evidence)?;
        if let Some(m) = self.fits {
            write!(f, "; it fits a {}", m.name())?;
        }
        Ok(())
    }
}

impl StreamEvidence {
    /// Takes in one valid data packet.
    pub(crate) fn observe(&mut self, packet: &DataPacket<'_>) {
        self.packets += 1;
        let ts = packet.timestamp_us();
        let dual = packet.return_mode() == ReturnMode::Dual;
        if let Some(prev) = self.last_timestamp {
            let delta = ((ts as u64 + MICROS_PER_HOUR as u64 - prev as u64) % MICROS_PER_HOUR as u64) as u32;
            if delta > 0 && delta < MAX_SPACING_US && self.spacings.len() < IDENTIFY_WINDOW as usize {
                self.spacings.push((delta, dual));
            }
        }
        self.last_timestamp = Some(ts);
        let signature = (packet.as_bytes()[super::packet::PRODUCT_ID_OFFSET], dual);
        match self.signature {
            _ if self.lead == 0 => (self.signature, self.lead) = (Some(signature), 1),
            Some(s) if s == signature => self.lead += 1,
            _ => self.lead -= 1,
        }
        let layout = layout_of(packet);
        // The widest layout seen wins: one packet of a four-bank stream says four banks.
        let rank = |l: BankLayout| l as u8;
        if self.layout.is_none_or(|l| rank(layout) > rank(l)) {
            self.layout = Some(layout);
        }
    }

    /// A payload of a data packet's length failed validation: the next spacing is not measured
    /// across it.
    pub fn interrupt(&mut self) {
        self.last_timestamp = None;
    }

    /// Valid packets observed so far.
    pub fn packets(&self) -> u32 {
        self.packets
    }

    /// Whether the evidence suffices for a verdict that agrees with it: [`IDENTIFY_PACKETS`] valid
    /// packets and, for a 16/32-laser layout, their four spacings.
    pub fn ready(&self) -> bool {
        let spacing_needed = self.layout == Some(BankLayout::Upper);
        self.packets >= IDENTIFY_PACKETS && (!spacing_needed || self.spacings.len() >= MIN_SPACINGS)
    }

    /// Whether [`IDENTIFY_WINDOW`] valid packets were seen: the verdict is due, agreeing or not.
    pub fn window_full(&self) -> bool {
        self.packets >= IDENTIFY_WINDOW
    }

    /// The median spacing of adjacent packets (us), once the spacing rule has its spacings.
    pub fn spacing_us(&self) -> Option<u32> {
        if self.spacings.len() < MIN_SPACINGS {
            return None;
        }
        let mut sorted: Vec<u32> = self.spacings.iter().map(|s| s.0).collect();
        sorted.sort_unstable();
        Some(sorted[sorted.len() / 2])
    }

    /// Whether most spacings fit `model` (`None`: too few measured, or not a 16/32-laser model).
    pub fn spacing_fits(&self, model: SensorModel) -> Option<bool> {
        if !UPPER_BANK_MODELS.contains(&model) || self.spacings.len() < MIN_SPACINGS {
            return None;
        }
        let fits = |s: &&(u32, bool)| {
            let (got, want) = (s.0 as f32, model.packet_period_us(s.1));
            (got - want).abs() <= SPACING_TOLERANCE * want
        };
        Some(self.spacings.iter().filter(fits).count() * 2 > self.spacings.len())
    }

    fn product(&self) -> Option<u8> {
        self.signature.map(|s| s.0)
    }

    fn dual(&self) -> bool {
        self.signature.is_some_and(|s| s.1)
    }

    /// Checks `configured` against the evidence.
    pub(crate) fn check(&self, configured: SensorModel) -> Result<(), ModelMismatch> {
        let mismatch = |reason: String| ModelMismatch {
            configured,
            reason,
            evidence: self.describe(),
            fits: self.identify().filter(|m| *m != configured),
        };
        if let Some(layout) = self.layout {
            if layout != configured.bank_layout() {
                return Err(mismatch(format!(
                    "its blocks carry {}, a {} sends {}",
                    layout.describe(),
                    configured.name(),
                    configured.bank_layout().describe()
                )));
            }
        }
        if !configured.has_factory_bytes() {
            return Ok(());
        }
        let spacing = self.spacing_fits(configured);
        if spacing == Some(false) {
            return Err(mismatch(format!(
                "packets {} us apart, a {} sends one every {:.0} us",
                self.spacing_us().unwrap_or(0),
                configured.name(),
                configured.packet_period_us(self.dual())
            )));
        }
        let named = self.product().and_then(|b| SensorModel::from_product_id(ProductId::from_byte(b)));
        if let Some(named) = named {
            let compatible =
                named == configured || (configured == SensorModel::Vlp16HiRes && named == SensorModel::Vlp16);
            if !compatible && spacing != Some(true) {
                return Err(mismatch(format!("its product byte names a {}", named.name())));
            }
        }
        Ok(())
    }

    /// The model the evidence names, if it names one.
    pub(crate) fn identify(&self) -> Option<SensorModel> {
        match self.layout? {
            BankLayout::FourBanks => Some(SensorModel::Vls128),
            // S2 and S3 decode alike here; neither sends a product byte.
            BankLayout::UpperLower => Some(SensorModel::Hdl64eS3),
            BankLayout::Upper => {
                let named = self
                    .product()
                    .and_then(|b| SensorModel::from_product_id(ProductId::from_byte(b)))
                    .filter(|m| UPPER_BANK_MODELS.contains(m));
                if self.spacing_us().is_none() {
                    return named;
                }
                let fits: Vec<SensorModel> =
                    UPPER_BANK_MODELS.into_iter().filter(|m| self.spacing_fits(*m) == Some(true)).collect();
                match named {
                    Some(m) if fits.contains(&m) => Some(m),
                    _ => fits.first().copied(),
                }
            }
        }
    }

    /// The evidence in words, e.g. "product byte 0x21 (HDL-32E), upper bank only, packets 553 us apart".
    pub(crate) fn describe(&self) -> String {
        let mut parts = Vec::new();
        if let Some(b) = self.product() {
            let named = SensorModel::from_product_id(ProductId::from_byte(b));
            parts.push(match named {
                Some(m) => format!("product byte {b:#04x} ({})", m.name()),
                None => format!("product byte {b:#04x} (no known model)"),
            });
        }
        if let Some(l) = self.layout {
            parts.push(l.describe().to_string());
        }
        match self.spacing_us() {
            Some(s) => parts.push(format!("packets {s} us apart{}", if self.dual() { ", dual return" } else { "" })),
            None => parts.push("packet spacing not measured".to_string()),
        }
        parts.join(", ")
    }
}

/// The bank layout one packet shows.
fn layout_of(packet: &DataPacket<'_>) -> BankLayout {
    let mut layout = BankLayout::Upper;
    for block in packet.blocks().take(packet.blocks_in_use()) {
        match block.bank() {
            Bank::Third | Bank::Fourth => return BankLayout::FourBanks,
            Bank::Lower => layout = BankLayout::UpperLower,
            Bank::Upper => {}
        }
    }
    layout
}
