// The side panel (Test, Live tuning) shown or folded away by the top bar's button; the choice
// is kept for this site (localStorage SIDE_KEY) and is body[data-side=open|collapsed], which
// the layout (css/dashboard.css) follows. Open the first time at any width: it holds Start,
// Stop and the gains, which a test needs.

const SIDE_KEY = "quartercar.side";

function remembered() {
  try {
    return localStorage.getItem(SIDE_KEY);
  } catch {
    return null; // storage refused (private mode): the choice lasts for this page only
  }
}

function remember(state) {
  try {
    localStorage.setItem(SIDE_KEY, state);
  } catch {
    // as above
  }
}

/** Wire `button` (aria-controls the panel); onToggle(open) after each change by the user. */
export function sidePanel(button, onToggle = () => {}) {
  const show = (open) => {
    document.body.dataset.side = open ? "open" : "collapsed";
    button.setAttribute("aria-expanded", String(open));
    button.title = `${open ? "Hide" : "Show"} the side panel (Test, Live tuning)`;
  };
  show(remembered() !== "collapsed");
  button.addEventListener("click", () => {
    const open = document.body.dataset.side !== "open";
    show(open);
    remember(open ? "open" : "collapsed");
    onToggle(open);
  });
}
